"""The focal-length sweep that starts the fit (track/focal.sweep_focal), on exact synthetic matches."""

import numpy as np
import pytest

from occlusar.geometry import cam_from_world_looking_at
from occlusar.track.focal import pinhole_equivalent_focal, sweep_focal


def _matches(f, n_frames=2, n=120, seed=0):
    rng = np.random.default_rng(seed)
    w, h = 1416, 1064
    X = rng.uniform([-2, -1.5, -0.5], [2, 1.5, 0.5], (n, 3))  # a facade with some relief
    out = []
    for i in range(n_frames):
        T = cam_from_world_looking_at(np.array([0.8 * i - 0.4, 0.2, -5.0]), np.zeros(3), np.array([0, -1.0, 0]))
        pc = X @ T[:3, :3].T + T[:3, 3]
        uv = f * pc[:, :2] / pc[:, 2:3] + [w / 2, h / 2]
        # a third of them wrong matches, as against a mesh's map
        bad = rng.random(n) < 0.33
        uv[bad] = rng.uniform([0, 0], [w, h], (bad.sum(), 2))
        out.append((X, uv))
    return out, (w, h)


def test_sweep_finds_the_focal_within_a_grid_step():
    matches, size = _matches(1490.0)
    grid = max(size) * np.geomspace(0.6, 1.7, 16)
    f = sweep_focal(matches, size, grid)
    step = grid[1] / grid[0]
    assert f is not None and 1 / step <= f / 1490.0 <= step, f
    assert sweep_focal([], size, grid) is None


def test_pinhole_equivalent_of_a_barrel_lens_is_what_a_pinhole_calibration_finds():
    import cv2

    w, h, f, k1 = 1416, 1064, 1487.6, -0.158
    assert pinhole_equivalent_focal(f, 0.0, (w, h)) == pytest.approx(f, rel=1e-9)
    # a pinhole (k = 0) calibrated on the lens's own projections of points seen all over the frame
    rng = np.random.default_rng(0)
    pix = rng.uniform([0, 0], [w, h], (3000, 2))
    seen = (pix - [w / 2, h / 2]) / f
    ideal = seen.copy()
    for _ in range(100):
        ideal = seen / (1 + k1 * np.sum(ideal * ideal, 1))[:, None]
    depth = rng.uniform(2.0, 6.0, (len(pix), 1))
    obj = np.hstack([ideal * depth, depth]).astype(np.float32)
    K0 = np.array([[1300.0, 0, w / 2 - 0.5], [0, 1300.0, h / 2 - 0.5], [0, 0, 1]])
    flags = (
        cv2.CALIB_USE_INTRINSIC_GUESS
        | cv2.CALIB_FIX_PRINCIPAL_POINT
        | cv2.CALIB_FIX_ASPECT_RATIO
        | cv2.CALIB_ZERO_TANGENT_DIST
        | cv2.CALIB_FIX_K1
        | cv2.CALIB_FIX_K2
        | cv2.CALIB_FIX_K3
    )
    img = (pix - 0.5).astype(np.float32).reshape(-1, 1, 2)
    _, K, _, _, _ = cv2.calibrateCamera([obj], [img], (w, h), K0, np.zeros(5), flags=flags)
    equivalent = pinhole_equivalent_focal(f, k1, (w, h))
    assert equivalent < 0.98 * f  # barrel: the pinhole is shorter
    assert K[0, 0] == pytest.approx(equivalent, rel=0.003), (K[0, 0], equivalent)
