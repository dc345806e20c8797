"""Vertex/normal maps and point-to-plane ICP on analytic depth maps."""

import numpy as np
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from occlusar.geometry import invert, rotation_error_deg, se3
from occlusar.rgbd.icp import ICPConfig, downsample_depth, icp, normal_map, pyramid, twist_to_se3, vertex_map


def test_vertex_and_normal_map_of_a_tilted_plane(scene):
    K, planes_depth, _ = scene
    # plane through (0, 0, 2) with normal (0, -sin a, -cos a) in the camera frame (tilted 30 deg about x)
    a = np.radians(30)
    n = np.array([0.0, -np.sin(a), -np.cos(a)])
    T = np.eye(4)  # camera = world
    depth = planes_depth(K, T, 320, 240, planes=((*n, -n @ np.array([0, 0, 2.0])),))
    V = vertex_map(depth, K)
    # V(p) = D(p) K^-1 [u, v, 1]
    u, v = 200, 50
    assert np.allclose(V[v, u], depth[v, u] * np.linalg.inv(K) @ [u, v, 1.0], atol=1e-6)
    # every vertex lies on the plane
    assert np.abs(V.reshape(-1, 3) @ n - n @ [0, 0, 2.0]).max() < 1e-5
    N = normal_map(V)
    inner = N[1:-1, 1:-1].reshape(-1, 3)
    assert np.all(np.abs(np.linalg.norm(inner, axis=1) - 1) < 1e-5)
    assert np.degrees(np.arccos(np.clip(inner @ n, -1, 1))).max() < 0.05  # faces the camera (n.z < 0)
    assert np.all(N[0] == 0) and np.all(N[:, -1] == 0)  # border: no neighbours


def test_pyramid_finest_level_holds_the_grid_pixels_of_the_full_maps(scene):
    K, planes_depth, look_at = scene
    depth = planes_depth(K, invert(look_at((0.2, -0.4, 1.0), (0.7, 2.0, 0.3))), 320, 240)
    depth[100:110, 50:70] = 0  # a hole
    depth[:, 200:] += 0.5  # a silhouette
    V, N, _, stride = pyramid(depth, K, 3, fine_step=2)[0]
    Vf = vertex_map(depth, K)
    Nf = normal_map(Vf, step=2)
    assert stride == 2 and V.shape == (120, 160, 3)
    assert np.abs(V - Vf[::2, ::2]).max() < 1e-6 and np.abs(N - Nf[::2, ::2]).max() < 1e-4
    assert np.array_equal(np.any(N != 0, -1), np.any(Nf[::2, ::2] != 0, -1))
    # ICP on it reads the same pixels as on the full maps with the same fine step
    full = [(Vf, Nf, K, 1)] + pyramid(depth, K, 3)[1:]
    a = icp(pyramid(depth, K, 3, fine_step=2), Vf, normal_map(Vf), K, np.eye(4))
    b = icp(full, Vf, normal_map(Vf), K, np.eye(4))
    assert abs(a.inlier_fraction - b.inlier_fraction) < 1e-3 and np.abs(a.ref_from_cam - b.ref_from_cam).max() < 1e-6


def test_pyramid_middle_level_on_the_coarse_grid_gives_the_same_alignment(scene):
    K, planes_depth, look_at = scene
    depth = planes_depth(K, invert(look_at((0.2, -0.4, 1.0), (0.7, 2.0, 0.3))), 320, 240)
    depth[100:110, 50:70] = 0  # a hole
    depth[:, 200:] += 0.5  # a silhouette
    grid = pyramid(depth, K, 3, fine_step=2, coarse_step=2)
    whole = pyramid(depth, K, 3, fine_step=2)
    V, N, K1, stride = grid[1]
    Vw, Nw, K1w, _ = whole[1]
    assert stride == 2 and V.shape == (60, 80, 3) and np.array_equal(K1, K1w)
    assert np.abs(V - Vw[::2, ::2]).max() < 1e-6 and np.abs(N - Nw[::2, ::2]).max() < 1e-4
    assert np.array_equal(np.any(N != 0, -1), np.any(Nw[::2, ::2] != 0, -1))
    # ICP (coarse_step 2 by default) reads the same level-1 pixels from either pyramid
    moved = look_at((0.22, -0.38, 1.01), (0.7, 2.0, 0.3))
    dt = planes_depth(K, invert(moved), 320, 240)
    Vt = vertex_map(dt, K)
    a = icp(grid, Vt, normal_map(Vt), K, np.eye(4))
    b = icp(whole, Vt, normal_map(Vt), K, np.eye(4))
    assert a.ok and b.ok and a.iterations == b.iterations
    assert np.abs(a.ref_from_cam - b.ref_from_cam).max() < 1e-6


def test_normal_map_is_empty_at_holes_and_silhouettes(scene):
    K, planes_depth, look_at = scene
    depth = np.full((40, 50), 2.0, np.float32)
    depth[:, 25:] = 3.0  # a depth jump of 1 m at column 25
    depth[10, 10] = 0  # a hole
    N = normal_map(vertex_map(depth, K))
    valid = np.any(N != 0, axis=-1)
    assert not valid[10, 9:12].any() and not valid[9:12, 10].any()
    assert not valid[:, 24:26].any()
    assert valid[20, 5] and valid[20, 40]


def test_downsample_keeps_edges_and_skips_holes():
    d = np.array([[1.0, 1.0, 2.0, 0.0], [1.0, 1.0, 2.0, 2.0]], np.float32)
    h = downsample_depth(d)
    assert h.shape == (1, 2)
    assert np.allclose(h, [[1.0, 2.0]])
    edge = np.array([[1.0, 3.0], [1.0, 1.0]], np.float32)  # 3.0 differs by 2 m from the block's reference
    assert np.allclose(downsample_depth(edge), [[1.0]])


def test_twist_exponential_matches_matrix_exponential():
    rng = np.random.default_rng(0)
    for _ in range(5):
        xi = rng.normal(0, 0.3, 6)
        w, t = xi[:3], xi[3:]
        M = np.zeros((4, 4))
        M[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
        M[:3, 3] = t
        assert np.allclose(twist_to_se3(xi), expm(M), atol=1e-9)


def _frames(scene, motion):
    K, planes_depth, look_at = scene
    world_from_a = look_at((0.1, -0.5, 1.0), (0.7, 2.0, 0.3))
    world_from_b = world_from_a @ motion
    da = planes_depth(K, invert(world_from_a), 320, 240)
    db = planes_depth(K, invert(world_from_b), 320, 240)
    return K, da, db


def test_icp_recovers_a_known_small_motion(scene):
    # 3 deg rotation about a tilted axis and 4 cm translation: a fast hand-held frame-to-frame motion
    motion = se3(
        Rotation.from_rotvec(np.radians(3.0) * np.array([0.3, 0.9, 0.3]) / np.linalg.norm([0.3, 0.9, 0.3])).as_matrix(),
        [0.03, -0.02, 0.02],
    )
    K, da, db = _frames(scene, motion)
    Vt = vertex_map(da, K)
    res = icp(pyramid(db, K, 3), Vt, normal_map(Vt), K, np.eye(4), ICPConfig(iterations=(5, 5, 10)))
    assert res.ok, res.reason
    assert np.linalg.norm(res.ref_from_cam[:3, 3] - motion[:3, 3]) < 1e-3  # < 1 mm
    assert rotation_error_deg(res.ref_from_cam[:3, :3], motion[:3, :3]) < 0.02
    assert res.inlier_fraction > 0.8 and res.rms < 1e-3


def test_icp_with_noise_stays_accurate_and_noise_free_start_is_not_needed(scene):
    rng = np.random.default_rng(1)
    motion = se3(Rotation.from_euler("y", 2.0, degrees=True).as_matrix(), [0.02, 0.0, -0.01])
    K, da, db = _frames(scene, motion)
    db = db + rng.normal(0, 0.003, db.shape).astype(np.float32) * (db > 0)  # 3 mm noise
    Vt = vertex_map(da, K)
    res = icp(pyramid(db, K, 3), Vt, normal_map(Vt), K, np.eye(4))
    assert res.ok
    assert np.linalg.norm(res.ref_from_cam[:3, 3] - motion[:3, 3]) < 3e-3
    assert rotation_error_deg(res.ref_from_cam[:3, :3], motion[:3, :3]) < 0.1


def test_icp_reports_failure_on_an_unrelated_frame(scene):
    K, planes_depth, look_at = scene
    _, da, _ = _frames(scene, np.eye(4))
    # a view of another place: a single far plane, nothing matches within the distance threshold
    other = np.full_like(da, 3.5)
    Vt = vertex_map(da, K)
    res = icp(pyramid(other, K, 3), Vt, normal_map(Vt), K, np.eye(4))
    assert not res.ok
    assert "matched" in res.reason or "residual" in res.reason
