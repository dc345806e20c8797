"""The final fit's ambient gradient and its pull towards 0 (`EstimateConfig.gradient_ridge`), per axis.

Synthetic cells of one normal each (a floor and two uprights), each with its own albedo and a cast shadow's
edge across it; the ambient brighter from above (1 + 0.3 n.z) and a key light 3x the ambient.
"""

import numpy as np
import pytest

from occlusar.light.estimate import EstimateConfig, _Fit


def _cells(seed=0, per_cell=60, n_cells=90):
    rng = np.random.default_rng(seed)
    faces = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, -1.0, 0]])
    d = np.array([0.5, -0.45, 0.74])
    d /= np.linalg.norm(d)
    nrm = np.repeat(faces[np.arange(n_cells) % 3], per_cell, axis=0)
    cell = np.repeat(np.arange(n_cells), per_cell)
    lit = rng.uniform(0, 1, len(cell)) < 0.5  # a shadow's edge through every cell
    albedo = np.repeat(rng.lognormal(np.log(0.3), 0.5, n_cells), per_cell)
    cos_v = np.clip(nrm @ d, 0, None) * lit
    g_true, r_true = np.array([0.0, 0.0, 0.3]), 3.0
    y = np.log(albedo * (1 + nrm @ g_true + r_true * cos_v)) + rng.normal(0, 0.02, len(cell))
    return y, cell, nrm, cos_v, r_true, g_true


def test_the_vertical_gradient_and_the_key_are_recovered_with_the_horizontal_pinned():
    y, cell, nrm, cos_v, r_true, g_true = _cells()
    fit = _Fit(y, cell, nrm, EstimateConfig().huber)
    fit.g_ridge = EstimateConfig().gradient_ridge  # the default: (0.01, 0.01, 3e-5)
    assert fit.g_ridge == (0.01, 0.01, 3e-5)
    r, g, _ = fit.solve(cos_v, iters=12)
    assert g[2] == pytest.approx(g_true[2], abs=0.05)
    assert r == pytest.approx(r_true, rel=0.05)
    assert abs(g[0]) < 0.02 and abs(g[1]) < 0.02


def test_one_equal_pull_weakens_the_gradient_and_the_key():
    """The earlier default, 3e-4 on each part: one-normal cells carry little of the gradient, so the pull
    wins and the floor's shadow depth goes to a weaker key over a weaker, tilted gradient."""
    y, cell, nrm, cos_v, r_true, g_true = _cells()
    fit = _Fit(y, cell, nrm, EstimateConfig().huber)
    fit.g_ridge = 3e-4
    r, g, _ = fit.solve(cos_v, iters=12)
    assert g[2] < 0.7 * g_true[2]
    assert r < 0.95 * r_true


def test_one_pull_is_the_same_pull_on_each_axis():
    y, cell, nrm, cos_v, _, _ = _cells(1)
    out = []
    for ridge in (3e-4, (3e-4, 3e-4, 3e-4)):
        fit = _Fit(y, cell, nrm, EstimateConfig().huber)
        fit.g_ridge = ridge
        out.append(fit.solve(cos_v, iters=6))
    assert out[0][0] == out[1][0] and np.array_equal(out[0][1], out[1][1])
