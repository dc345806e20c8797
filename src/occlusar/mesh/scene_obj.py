"""The scene mesh's OBJ text, byte for byte what Open3D's `write_triangle_mesh` writes for it, in a fraction
of the time.

Open3D's OBJ writer ends every line with `std::endl`, a flush: one write call per line, about 1.5 s for the
65k vertices and 128k faces of Sceaux's mesh (its binary PLY takes a tenth of that). Here the lines are
formatted in one `%` operation per block and written at once. The layout is Open3D's for a mesh with vertex
normals and no texture coordinates: a four-line header, per vertex `v x y z [r g b]` then `vn nx ny nz`, then
`f a//a b//b c//c` (1-based). Numbers are C++ stream output at its default precision, which is printf's `%g`.
Any other mesh (no vertex normals, texture coordinates, materials, non-finite values) is left to Open3D.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def obj_text(mesh, name: str) -> str | None:
    """OBJ text of an open3d.geometry.TriangleMesh (legacy) as Open3D writes it with vertex normals and
    colours, object `name`; None when the mesh has what this layout does not cover."""
    if not mesh.has_vertex_normals() or mesh.has_triangle_uvs() or mesh.has_triangle_material_ids():
        return None
    v, n, f = np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals), np.asarray(mesh.triangles)
    cols = [v] + ([np.asarray(mesh.vertex_colors)] if mesh.has_vertex_colors() else []) + [n]
    rows = np.hstack(cols)
    if not np.isfinite(rows).all():
        return None
    vfmt = "v" + " %g" * (3 * (len(cols) - 1)) + "\nvn %g %g %g\n"
    head = (
        f"# Created by Open3D \n# object name: {name}\n# number of vertices: {len(v)}\n"
        f"# number of triangles: {len(f)}\n"
    )
    fi = np.repeat(f.astype(np.int64) + 1, 2, axis=1)  # a//a b//b c//c
    return head + _lines(vfmt, rows) + _lines("f %d//%d %d//%d %d//%d\n", fi)


def _lines(fmt: str, rows: np.ndarray) -> str:
    return (fmt * len(rows)) % tuple(rows.ravel().tolist()) if len(rows) else ""


def write_obj(mesh, path: Path) -> bool:
    """Write the mesh to `path` as OBJ (object name: the file's stem), Open3D's bytes; False when it cannot
    (as Open3D's writer reports a failure)."""
    text = obj_text(mesh, Path(path).stem)
    if text is None:
        from .open3d_import import open3d

        return open3d().io.write_triangle_mesh(
            str(path),
            mesh,
            write_ascii=False,
            write_vertex_normals=True,
            write_vertex_colors=True,
            print_progress=False,
        )
    with open(path, "w", newline="\n") as fh:
        fh.write(text)
    return True
