"""The final fit's ambient gradient and its pull towards 0 (`EstimateConfig.gradient_ridge`), per axis.

Synthetic cells of one normal each (a floor and two uprights), each with its own albedo and a cast shadow's
edge across it; the ambient brighter from above (1 + 0.3 n.z) and a key light 3x the ambient.
"""

import numpy as np
import pytest

from occlusar.light.estimate import EstimateConfig, _Fit


def _cells(seed=0, per_cell=60, n_cells=90, g_z=0.3):
    rng = np.random.default_rng(seed)
    faces = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, -1.0, 0]])
    d = np.array([0.5, -0.45, 0.74])
    d /= np.linalg.norm(d)
    nrm = np.repeat(faces[np.arange(n_cells) % 3], per_cell, axis=0)
    cell = np.repeat(np.arange(n_cells), per_cell)
    lit = rng.uniform(0, 1, len(cell)) < 0.5  # a shadow's edge through every cell
    albedo = np.repeat(rng.lognormal(np.log(0.3), 0.5, n_cells), per_cell)
    cos_v = np.clip(nrm @ d, 0, None) * lit
    g_true, r_true = np.array([0.0, 0.0, g_z]), 3.0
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


def _bounded_fit(y, cell, nrm, cos_v, bound):
    fit = _Fit(y, cell, nrm, EstimateConfig().huber)
    fit.g_ridge = EstimateConfig().gradient_ridge
    fit.g_min_z = bound
    return fit.solve(cos_v, iters=12)


def test_the_vertical_bound_leaves_an_ambient_brighter_from_above_as_it_is():
    y, cell, nrm, cos_v, _, _ = _cells(2)
    assert EstimateConfig().min_vertical_gradient == 0.0
    free, bounded = _bounded_fit(y, cell, nrm, cos_v, None), _bounded_fit(y, cell, nrm, cos_v, 0.0)
    assert free[0] == bounded[0] and np.array_equal(free[1], bounded[1])


def test_the_vertical_bound_holds_and_refits_the_rest_at_it():
    """Data whose ambient is brighter from below (-0.2): unbounded, the fit finds it; bounded at 0, the
    gradient's vertical part sits on the bound and the key and the rest are refitted there: a better fit
    than the key alone with no gradient, a worse one than the unbounded."""
    y, cell, nrm, cos_v, _, _ = _cells(3, g_z=-0.2)
    free = _bounded_fit(y, cell, nrm, cos_v, None)
    assert free[1][2] == pytest.approx(-0.2, abs=0.05)
    r, g, cost = _bounded_fit(y, cell, nrm, cos_v, 0.0)
    assert g[2] == pytest.approx(0.0, abs=1e-12)
    held = _Fit(y, cell, nrm, EstimateConfig().huber).solve(cos_v, iters=12, g_free=False)
    assert free[2] < cost < 0.5 * held[2]
    assert abs(r - free[0]) > 0.05 * free[0]
