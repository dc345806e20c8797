"""The occluder: decimation of the scene mesh for the depth mask, and its cache in the workspace."""

import numpy as np
import trimesh

from occlusar.composite.occluder import decimate_occluder


def test_decimation_keeps_the_surface_and_the_face_budget():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=1.0)  # 20480 faces
    small = decimate_occluder(sphere, 2000)
    assert 1500 <= len(small.faces) <= 2000
    r = np.linalg.norm(small.vertices, axis=1)
    assert np.abs(r - 1.0).max() < 0.01  # vertices stay on the sphere (1 % of its radius)
    # the silhouette area seen along z stays within 1 % of the original's (pi r^2 for a sphere)
    proj = lambda m: m.area_faces[m.face_normals[:, 2] > 0] @ m.face_normals[m.face_normals[:, 2] > 0, 2]
    assert abs(proj(small) / proj(sphere) - 1.0) < 0.01


def test_small_meshes_and_zero_budget_are_left_alone():
    box = trimesh.creation.box()
    assert decimate_occluder(box, 1000) is box
    sphere = trimesh.creation.icosphere(subdivisions=3)
    assert decimate_occluder(sphere, 0) is sphere


def test_the_decimated_occluder_is_cached_per_mesh_file_and_rebuilt_for_a_new_one(tmp_path, monkeypatch):
    import occlusar.composite.occluder as stage
    from occlusar.workspace import Workspace

    ws = Workspace(tmp_path / "ws")
    path = tmp_path / "scene.ply"
    sphere = trimesh.creation.icosphere(subdivisions=5)
    sphere.export(path)
    calls = []
    real = stage.decimate_occluder
    monkeypatch.setattr(stage, "decimate_occluder", lambda m, n: calls.append(n) or real(m, n))
    first = stage.cached_occluder(ws, sphere, path, 2000)
    assert ws.occluder_path(path, 2000).is_file() and calls == [2000]
    again = stage.cached_occluder(ws, sphere, path, 2000)
    assert calls == [2000]  # read from the cache
    assert len(again.faces) == len(first.faces) and np.allclose(again.vertices, first.vertices, atol=1e-6)
    trimesh.creation.icosphere(subdivisions=4).export(path)  # the mesh file changes: a new cache, the old one goes
    stage.cached_occluder(ws, trimesh.load(path, process=False), path, 2000)
    assert calls == [2000, 2000]
    assert len(list(ws.occluder_path(path, 2000).parent.glob("occluder_2000_*.ply"))) == 1
