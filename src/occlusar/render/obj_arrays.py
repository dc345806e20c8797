"""Plain OBJ (+ MTL) files read with numpy into the arrays `view.gl.ArrayRenderer` draws, without trimesh.

The common case of a virtual object: one object, one material with a diffuse colour (`Kd`), triangles
(`f a b c`, with or without `/vt/vn` parts). The result is what trimesh's loader and pyrender's
`Mesh.from_trimesh(..., smooth=False)` make of the same file, so the same pixels: one primitive of per-corner
positions (float32) in the file's face order, each face's unit normal (float64 cross product of its edges,
as trimesh, zero for a degenerate face), the colour as trimesh rounds it to 8 bits, alpha blending on, back
faces culled. Anything else (textures, vertex colours, several materials, objects or groups, polygons,
negative or bad indices, transparency, a missing material file) returns None: the caller loads the file
with trimesh as before.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..view.gl import Primitive

_IGNORED = {"vn", "vt", "s", "l"}
_MTL_IGNORED = {"ka", "ks", "ke", "ns", "ni", "illum", "newmtl"}


def read_plain_obj(path: str | Path) -> tuple[np.ndarray, np.ndarray, Primitive] | None:
    """(vertices (V, 3) float64, faces (F, 3) int64, the primitive) of an OBJ of the common case (see the
    module docstring), else None."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    verts, faces, libs, mats, groups = [], [], [], [], 0
    for line in text.splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        kw = parts[0]
        if kw == "v":
            if len(parts) != 4:
                return None  # vertex colours or a bad line: trimesh's reading
            verts.append(parts[1:])
        elif kw == "f":
            if len(parts) != 4:
                return None
            faces.append([c.split("/", 1)[0] for c in parts[1:]])
        elif kw == "mtllib":
            libs.append(line.split(None, 1)[1].strip() if len(parts) > 1 else "")
        elif kw == "usemtl":
            mats.append(parts[1] if len(parts) > 1 else "")
        elif kw in ("o", "g"):
            groups += 1
        elif kw not in _IGNORED:
            return None
    if not faces or not verts or len(libs) != 1 or len(set(mats)) != 1 or groups > 1:
        return None
    try:
        v = np.array(verts, dtype=np.float64)
        f = np.array(faces, dtype=np.int64) - 1
    except ValueError:
        return None
    if f.min() < 0 or f.max() >= len(v) or not np.all(np.isfinite(v)):
        return None
    colour = _diffuse(path.parent / libs[0], mats[0])
    if colour is None:
        return None
    tri = v[f]
    normals = _face_normals(tri)
    prim = Primitive(
        positions=tri.reshape(-1, 3).astype(np.float32),
        normals=np.repeat(normals, 3, axis=0).astype(np.float32),
        base_color=(colour / 255.0).astype(np.float32),
        blend=True,
        transparent=False,
        double_sided=False,
    )
    return v, f, prim


def _diffuse(mtl: Path, name: str) -> np.ndarray | None:
    """The material `name`'s Kd as trimesh keeps it: RGBA uint8 (rounded, alpha 255); None when the library
    is missing or the material has more than a plain colour."""
    try:
        text = mtl.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    current, kd, found = None, None, False
    for line in text.splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        kw = parts[0].lower()
        if kw == "newmtl":
            current = parts[1] if len(parts) > 1 else ""
            found = found or current == name
            continue
        if current != name:
            continue
        if kw == "kd":
            try:
                kd = [float(x) for x in parts[1:]]
            except ValueError:
                return None
        elif kw == "d":
            if len(parts) != 2 or parts[1] not in ("1", "1.0", "1.0000", "1.000000"):
                return None
        elif kw not in _MTL_IGNORED:
            return None  # textures, transparency (Tr) and the rest: trimesh's reading
    if not found or kd is None or len(kd) != 3 or not np.all(np.isfinite(kd)):
        return None
    rgb = np.clip(np.array(kd, np.float64) * 255, 0.0, 255).round()
    return np.append(rgb, 255).astype(np.uint8)


def _face_normals(tri: np.ndarray) -> np.ndarray:
    """Unit normals (F, 3) float64 of triangles (F, 3, 3), trimesh's arithmetic; zero where degenerate."""
    vectors = tri[:, 1:, :] - tri[:, :2, :]
    crosses = np.cross(vectors[:, 0], vectors[:, 1])
    norm = np.sqrt(np.dot(crosses * crosses, [1.0, 1.0, 1.0]))
    valid = norm > 1e-12
    out = np.zeros_like(crosses)
    out[valid] = crosses[valid] / norm[valid].reshape((-1, 1))
    return out
