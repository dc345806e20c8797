"""The one ray caster (occlusar.view.raycast.MeshCaster): depth, back faces, exact hits, distances, the budget."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest
import trimesh

from occlusar.camera import Camera
from occlusar.geometry import cam_from_world_looking_at
from occlusar.view.raycast import MeshCaster

K = np.array([[120.0, 0.0, 40.0], [0.0, 120.0, 30.0], [0.0, 0.0, 1.0]])  # 80 x 60, COLMAP convention


def wall(z=2.0, flip=False):
    """A 20 m square at depth z facing the camera at the origin looking along +z (normal -z; +z if flipped)."""
    v = np.array([[-10, -10, z], [10, -10, z], [10, 10, z], [-10, 10, z]], float)
    f = np.array([[0, 2, 1], [0, 3, 2]])
    return v, (f[:, ::-1] if flip else f)


def test_depth_image_of_a_wall_is_its_distance_and_zero_beside_it():
    v, f = wall(2.0)
    c = MeshCaster(v[:, :] * [0.01, 1, 1], f)  # 20 cm wide: most pixels see nothing
    depth = c.depth_image(K, np.eye(4), 80, 60)
    assert depth.shape == (60, 80) and depth.dtype == np.float32
    hit = depth > 0
    np.testing.assert_allclose(depth[hit], 2.0, atol=1e-6)
    # columns whose pixel centre ray passes |x| <= 0.1 m at 2 m: |c + 0.5 - 40| <= 6
    cols = np.flatnonzero(hit.any(0))
    assert cols.min() == 34 and cols.max() == 45


def test_depth_map_of_a_camera_equals_depth_image_for_a_pinhole():
    v, f = wall(3.0)
    c = MeshCaster(v, f)
    cfw = cam_from_world_looking_at([0.3, -0.2, 0.0], [0.0, 0.1, 3.0])
    cam = Camera.from_K(K, 80, 60, convention="colmap")
    np.testing.assert_allclose(c.depth_map(cam, cfw), c.depth_image(K, cfw, 80, 60), rtol=1e-5)
    z, n = c.depth_at(cam, cfw, np.array([[39.0, 29.0]]))  # OpenCV: the centre of pixel (29, 39)
    assert z[0] == pytest.approx(c.depth_image(K, cfw, 80, 60)[29, 39], rel=1e-5)
    assert abs(abs(n[0] @ (cfw[:3, :3] @ [0, 0, 1.0])) - 1) < 1e-6  # the wall's normal, camera frame


def test_front_depth_passes_through_back_faces():
    near_v, near_f = wall(1.0, flip=True)  # seen from behind: a renderer culls it
    far_v, far_f = wall(2.5)
    c = MeshCaster(np.r_[near_v, far_v], np.r_[near_f, far_f + 4])
    xy = np.array([[40.0, 30.0], [10.0, 50.0]])
    z, cos = c.front_depth(K, np.eye(4), xy)
    d_cam = np.c_[xy, np.ones(2)] @ np.linalg.inv(K).T
    np.testing.assert_allclose(z, 2.5, atol=1e-5)
    np.testing.assert_allclose(cos, 1 / np.linalg.norm(d_cam, axis=1), atol=1e-6)
    t, _ = c.cast(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))
    assert t[0] == pytest.approx(1.0, abs=1e-6)  # a plain cast stops at the back face


def test_exact_hit_is_float64_on_the_face_and_none_on_a_miss():
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    c = MeshCaster.from_trimesh(ball)
    o, d = np.array([0.0123, -3.0, 0.0456]), np.array([0.0, 2.0, 0.0])
    t, p, f = c.exact_hit(o, d)
    a, b, e = ball.vertices[ball.faces[f]]
    assert abs((p - a) @ np.cross(b - a, e - a)) < 1e-12  # on the face's plane to float64 precision
    np.testing.assert_allclose(p, o + t * d, atol=1e-15)
    assert p[1] < 0  # the near side
    assert c.exact_hit(o, -d) is None
    assert MeshCaster(np.zeros((0, 3)), np.zeros((0, 3), int)).exact_hit(o, d) is None


def test_distance_to_the_surface():
    v, f = wall(2.0)
    pts = np.array([[0.0, 0.0, 0.5], [1.0, 2.0, 2.0], [0.0, 0.0, 4.0]])
    np.testing.assert_allclose(MeshCaster(v, f).distance(pts), [1.5, 0.0, 2.0], atol=1e-6)


def test_a_cast_past_its_budget_ends_the_process_instead_of_hanging():
    # Open3D holds the GIL while it casts, so only a native timer can stop it: 4M rays take ~1 s here
    code = textwrap.dedent("""
        import numpy as np, trimesh
        from occlusar.view.raycast import MeshCaster
        m = trimesh.creation.icosphere(subdivisions=5)
        rays = np.zeros((4_000_000, 6), np.float32)
        rays[:, 2], rays[:, 5] = -5, 1
        c = MeshCaster(m.vertices, m.faces, budget_s=0)  # an unguarded BVH build: only the cast is timed
        c.budget_s = 0.02
        c.cast_rays(rays)
        print("finished")
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 1 and "finished" not in p.stdout
    assert "Timeout" in p.stderr and "cast_rays" in p.stderr
