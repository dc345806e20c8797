"""The occluder mesh decimation of the composite stage."""

import numpy as np
import trimesh

from occlusar.render.stage import decimate_occluder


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
