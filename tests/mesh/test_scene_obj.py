"""The scene mesh's OBJ writer gives Open3D's bytes."""

import numpy as np

from occlusar.mesh.open3d_import import open3d
from occlusar.mesh.scene_obj import obj_text, write_obj


def _mesh(colours: bool):
    o3d = open3d()
    m = o3d.geometry.TriangleMesh.create_sphere(0.7, resolution=12)
    rng = np.random.default_rng(5)
    v = np.asarray(m.vertices) * rng.choice([1e-7, 1e-3, 1.0, 123.456789, 4.2e6], (len(m.vertices), 1))
    v[0] = [-0.0, 0.0, 1e-320]  # signed zero and a subnormal: printf's %g as C++ streams print them
    m.vertices = o3d.utility.Vector3dVector(v)
    m.compute_vertex_normals()
    if colours:
        m.vertex_colors = o3d.utility.Vector3dVector(rng.uniform(0, 1, (len(v), 3)))
    return m


def test_obj_bytes_are_open3ds(tmp_path):
    o3d = open3d()
    for colours in (True, False):
        m = _mesh(colours)
        ours, theirs = tmp_path / f"scene{colours:d}.obj", tmp_path / "ref" / f"scene{colours:d}.obj"
        theirs.parent.mkdir(exist_ok=True)
        assert write_obj(m, ours)
        o3d.io.write_triangle_mesh(
            str(theirs), m, write_ascii=False, write_vertex_normals=True, write_vertex_colors=True, print_progress=False
        )
        assert ours.read_bytes() == theirs.read_bytes()
        assert b"e-07 " in ours.read_bytes() and b"e+06 " in ours.read_bytes() and b"//" in ours.read_bytes()


def test_meshes_outside_the_layout_go_to_open3d(tmp_path):
    m = _mesh(True)
    m.vertex_normals = open3d().utility.Vector3dVector()
    assert obj_text(m, "scene") is None
    assert write_obj(m, tmp_path / "scene.obj") and (tmp_path / "scene.obj").read_bytes().startswith(
        b"# Created by Open3D"
    )
