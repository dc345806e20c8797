"""Triangle meshes as plain arrays (`MeshArrays`) and binary PLY files read into them with numpy.

The occluder only needs vertices and faces: reading the scene mesh without trimesh keeps trimesh's import
(~0.7 CPU s, most of it scipy.spatial) off the compositor's first frame. `read_plain_ply` reads the
binary little-endian PLY files that occlusar and trimesh write (a vertex element of scalar properties with
x, y, z among them, a face element whose one property is a list of vertex indices, every face a triangle)
and returns None for anything else (then trimesh reads it, as before).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

_SCALARS = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2", "ushort": "u2",
    "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4",
    "double": "f8", "float64": "f8",
}  # fmt: skip


def used_vertices(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The rows of `vertices` (N, 3) that `faces` (M, 3) use, in index order: `vertices[np.unique(faces)]`
    without `np.unique`, whose first call imports `numpy.ma` (~0.03 CPU s, holding the GIL) on numpy 2."""
    used = np.zeros(len(vertices), bool)
    used[np.asarray(faces).ravel()] = True
    return vertices[used]


class MeshArrays:
    """A triangle mesh: vertices (N, 3) float64 and faces (M, 3) int64 (world frame unless said)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.vertices = np.asarray(vertices, np.float64)
        self.faces = np.asarray(faces, np.int64)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3): the smallest and largest coordinates of the vertices the faces use."""
        used = used_vertices(self.vertices, self.faces) if len(self.faces) else self.vertices
        return np.array([used.min(0), used.max(0)])

    @property
    def area(self) -> float:
        tri = self.vertices[self.faces]
        return float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum() / 2)


def read_plain_ply(path: str | Path) -> MeshArrays | None:
    """The mesh of a binary little-endian triangle PLY (see the module docstring), else None."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError:
        return None
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        return None
    try:
        header = data[:end].decode("ascii").splitlines()
    except UnicodeDecodeError:
        return None
    elements: list[list] = []  # [name, count, [(property, dtype) or ("list", count dtype, item dtype)]]
    fmt = None
    for line in header[1:]:
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format":
            fmt = parts[1:]
        elif parts[0] == "element" and len(parts) == 3:
            elements.append([parts[1], int(parts[2]), []])
        elif parts[0] == "property" and elements:
            if parts[1] == "list" and len(parts) == 5 and parts[2] in _SCALARS and parts[3] in _SCALARS:
                elements[-1][2].append(("list", _SCALARS[parts[2]], _SCALARS[parts[3]], parts[4]))
            elif len(parts) == 3 and parts[1] in _SCALARS:
                elements[-1][2].append((parts[2], _SCALARS[parts[1]]))
            else:
                return None
        else:
            return None
    if fmt != ["binary_little_endian", "1.0"] or [e[0] for e in elements] != ["vertex", "face"]:
        return None
    (_, nv, vprops), (_, nf, fprops) = elements
    if any(p[0] == "list" for p in vprops) or not {"x", "y", "z"} <= {p[0] for p in vprops}:
        return None
    if len(fprops) != 1 or fprops[0][0] != "list" or fprops[0][3] not in ("vertex_indices", "vertex_index"):
        return None
    vtype = np.dtype([(name, "<" + t) for name, t in vprops])
    _, count_t, index_t, _ = fprops[0]
    ftype = np.dtype([("n", "<" + count_t), ("i", "<" + index_t, (3,))])
    start = end + len(b"end_header\n")
    if len(data) != start + nv * vtype.itemsize + nf * ftype.itemsize:
        return None  # a polygon, trailing data or a short file
    v = np.frombuffer(data, vtype, nv, start)
    f = np.frombuffer(data, ftype, nf, start + nv * vtype.itemsize)
    if nf == 0 or not np.all(f["n"] == 3):
        return None
    vertices = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    return MeshArrays(vertices, f["i"].astype(np.int64))
