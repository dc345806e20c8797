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
