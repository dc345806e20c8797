"""The focal-length sweep that starts the fit (track/focal.sweep_focal), on exact synthetic matches."""

import numpy as np

from occlusar.geometry import cam_from_world_looking_at
from occlusar.track.focal import sweep_focal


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
