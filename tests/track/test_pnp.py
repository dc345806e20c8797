"""track.pnp on exact correspondences: the pose comes back, outliers are rejected, too few points fail."""

import numpy as np
from scipy.spatial.transform import Rotation

from occlusar.camera import Camera
from occlusar.geometry import se3
from occlusar.track.pnp import project, solve_pnp


def test_solve_pnp_recovers_the_pose_and_rejects_outliers():
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-1, 1, (200, 2)), rng.uniform(3, 6, 200)])
    cfw = se3(Rotation.from_euler("xyz", [4, -7, 12], degrees=True).as_matrix(), [0.2, -0.1, 0.3])
    cam = Camera.from_params(500, 500, 320, 240, 640, 480, dist=(-0.05, 0.01, 0, 0))
    uv, z = project(cam, cfw, X)
    assert np.all(z > 0)
    # project() is OpenCV's convention: COLMAP's Camera.project lands 0.5 px further on both axes
    Xc = X @ cfw[:3, :3].T + cfw[:3, 3]
    np.testing.assert_allclose(cam.project(Xc), uv + 0.5, atol=1e-9)
    bad = uv.copy()
    bad[:30] += rng.uniform(20, 60, (30, 2))  # 15 % gross outliers
    sol = solve_pnp(cam, X, bad, thr=2.0)
    assert sol is not None
    np.testing.assert_allclose(sol.cam_from_world, cfw, atol=1e-6)
    assert not sol.inliers[:30].any() and sol.inliers[30:].all()
    assert sol.rms < 1e-6 and 3 < sol.depth < 7
    assert solve_pnp(cam, X[:5], uv[:5], thr=2.0) is None


def test_robust_refinement_discounts_inliers_a_few_pixels_off():
    # 10 % of the correspondences 1.5-2.5 px off (inside the 3 px inlier threshold) pull least squares;
    # the Huber-weighted refinement lands nearer the true pose
    rng = np.random.default_rng(1)
    X = np.column_stack([rng.uniform(-1, 1, (300, 2)), rng.uniform(3, 6, 300)])
    cfw = se3(Rotation.from_euler("xyz", [-3, 5, 2], degrees=True).as_matrix(), [0.1, 0.05, -0.2])
    cam = Camera.from_params(1000, 1000, 640, 360, 1280, 720)
    uv, _ = project(cam, cfw, X)
    xy = uv + rng.normal(0, 0.2, uv.shape)
    xy[:30] += np.array([1.5, 1.5]) + rng.uniform(0, 0.7, (30, 2))  # one-sided: a bias, not noise
    plain = solve_pnp(cam, X, xy, thr=3.0)
    robust = solve_pnp(cam, X, xy, thr=3.0, robust_px=0.5)
    assert plain.inliers.all() and robust.inliers.all()

    def displacement(sol):
        return np.linalg.norm(project(cam, sol.cam_from_world, X)[0] - uv, axis=1).mean()

    assert displacement(robust) < 0.6 * displacement(plain)


def test_weights_discount_the_points_given_a_large_sigma():
    rng = np.random.default_rng(2)
    X = np.column_stack([rng.uniform(-1, 1, (200, 2)), rng.uniform(3, 6, 200)])
    cfw = se3(Rotation.from_euler("xyz", [2, -4, 1], degrees=True).as_matrix(), [0.0, 0.1, 0.1])
    cam = Camera.from_params(1000, 1000, 640, 360, 1280, 720)
    uv, _ = project(cam, cfw, X)
    xy = uv.copy()
    xy[:40] += 1.0  # points their photos disagreed on
    sigma = np.full(200, 0.5)
    sigma[:40] = 5.0
    plain = solve_pnp(cam, X, xy, thr=3.0)
    weighted = solve_pnp(cam, X, xy, thr=3.0, sigma=sigma)
    err = [np.linalg.norm(project(cam, s.cam_from_world, X)[0] - uv, axis=1).mean() for s in (plain, weighted)]
    assert err[1] < 0.1 * err[0]


def test_point_errors_are_the_mean_photo_reprojection_error():
    from occlusar.track.map import TrackingMap, point_errors

    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    X = np.array([[0.0, 0, 4], [0.5, 0.2, 5], [-0.4, 0.3, 3]])
    poses = np.stack([se3(np.eye(3), [0, 0, 0]), se3(np.eye(3), [0.3, 0, 0])])
    obs_point, obs_image, obs_xy = [], [], []
    for k, cfw in enumerate(poses):
        Xc = X @ cfw[:3, :3].T + cfw[:3, 3]
        uv = Xc[:, :2] / Xc[:, 2:] @ K[:2, :2].T + K[:2, 2]
        for p in range(3):
            obs_point.append(p), obs_image.append(k), obs_xy.append(uv[p] + ([2.0, 0.0] if (p, k) == (1, 1) else 0))
    tmap = TrackingMap(
        X,
        np.array(obs_point),
        np.array(obs_image),
        np.array(obs_xy, np.float32),
        np.zeros((6, 128), np.uint8),
        np.array(["a", "b"]),
        poses,
        np.stack([K, K]),
        np.array([[640, 480]] * 2),
        K,
        np.array([640, 480]),
    )
    np.testing.assert_allclose(point_errors(tmap), [0.0, 1.0, 0.0], atol=1e-4)
