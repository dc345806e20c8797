"""`_Fit.solve_many`: K candidate key terms fitted side by side give, bit for bit, what one plain fit of each gives.

The reference is the fit written out for one candidate (Gauss-Newton with Huber reweighting, cell offsets
eliminated), the form the estimate used before the searches batched their candidates.
"""

import numpy as np
import pytest

from occlusar.light.estimate import _Fit


def _plain_solve(y, cell, n, huber, cos_v, iters, g_free, g_ridge):
    n_cells = int(cell.max()) + 1

    def demean(v, w):
        s = np.bincount(cell, v * w, n_cells)
        c = np.bincount(cell, w, n_cells)
        return v - (s / np.maximum(c, 1e-12))[cell]

    r, g, w = 1.0, np.zeros(3), np.ones(len(y))
    for _ in range(iters):
        s = np.maximum(1 + n[:, 0] * g[0] + n[:, 1] * g[1] + n[:, 2] * g[2] + r * cos_v, 1e-3)
        res = demean(y - np.log(s), w)
        a = np.abs(res)
        w = np.where(a < huber, 1.0, huber / np.maximum(a, 1e-12))
        cols = [cos_v / s] + ([n[:, k] / s for k in range(3)] if g_free else [])
        jd = [demean(c, w) for c in cols]
        k = len(jd)
        A = np.array([[np.sum(w * jd[i] * jd[j]) for j in range(k)] for i in range(k)]) + 1e-6 * np.eye(k)
        b = np.array([np.sum(w * jd[i] * res) for i in range(k)])
        if g_free:
            lam = np.broadcast_to(np.asarray(g_ridge, np.float64), (3,)) * float(np.sum(w))
            A[1:, 1:] += np.diag(lam)
            b[1:] -= lam * g
        step = np.linalg.solve(A, b)
        r = float(np.clip(r + step[0], 0.0, 50.0))
        if g_free:
            g = g + step[1:]
            g *= min(1.0, 0.9 / max(float(np.linalg.norm(g)), 1e-12))
    s = np.maximum(1 + n[:, 0] * g[0] + n[:, 1] * g[1] + n[:, 2] * g[2] + r * cos_v, 1e-3)
    a = np.abs(demean(y - np.log(np.maximum(s, 1e-6)), w))
    cost = float(np.mean(np.where(a < huber, 0.5 * a * a, huber * (a - 0.5 * huber))))
    return r, g, cost, w


def _scene(seed=1, n_pts=3000, n_cells=70):
    rng = np.random.default_rng(seed)
    nrm = rng.normal(size=(n_pts, 3))
    nrm[:, 2] = np.abs(nrm[:, 2])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    cell = rng.integers(0, n_cells, n_pts)
    cell[:n_cells] = np.arange(n_cells)
    dirs = rng.normal(size=(7, 3))
    dirs[:, 2] = np.abs(dirs[:, 2]) + 0.3
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    lit = rng.uniform(size=(7, n_pts)) < 0.7
    cos_v = np.clip(dirs @ nrm.T, 0, None) * lit  # (7, N): 7 candidate keys with their shadows
    albedo = rng.lognormal(np.log(0.3), 0.6, n_cells)[cell]
    y = np.log(albedo * (1 + 0.2 * nrm[:, 2] + 2.5 * cos_v[0])) + rng.normal(0, 0.1, n_pts)
    return y, cell, nrm, cos_v


@pytest.mark.parametrize(
    "iters,g_free,g_ridge", [(3, False, 0.0), (4, False, 0.0), (3, True, 0.0), (12, True, (0.01, 0.01, 3e-5))]
)
def test_batched_candidates_equal_one_plain_fit_each(iters, g_free, g_ridge):
    y, cell, nrm, cos_v = _scene()
    fit = _Fit(y, cell, nrm, 0.15)
    fit.g_ridge = g_ridge
    got = fit.solve_many(cos_v, iters=iters, g_free=g_free)
    assert len(got) == len(cos_v)
    for (r, g, cost), cv in zip(got, cos_v):
        r0, g0, cost0, w0 = _plain_solve(y, cell, nrm, 0.15, cv, iters, g_free, g_ridge)
        assert r == r0 and cost == cost0 and np.array_equal(g, g0)  # the same values, not just close ones
    assert np.array_equal(fit.w, w0)  # the weights left are the last candidate's, as after its own fit
    r1, g1, c1 = fit.solve(cos_v[3], iters=iters, g_free=g_free)
    assert (r1, c1) == got[3][::2] and np.array_equal(g1, got[3][1])
    assert len({round(c, 9) for _, _, c in got}) > 1  # the candidates do differ: the check above is not vacuous
