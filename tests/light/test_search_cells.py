"""The search's albedo cells (`EstimateConfig.search_cells`): cubes split by orientation keep albedo changes
where a wall meets the floor out of the key's ratio.

A synthetic corner: a floor (normal up) and a wall (normal -y) meet along a line, each with its own albedo
(the wall darker), textured; a key light 3x the ambient casts a shadow strip across the floor. In cubes
alone, those at the junction hold both surfaces, and the key's cosine (0.8 on the floor, 0.35 on the wall)
is fitted to the albedo step as well as to the shadows: here the ratio comes out 14-21 % low over seeds 0-3.
"""

import numpy as np
import pytest

from occlusar.light.estimate import EstimateConfig, _Fit, cells, normal_cells


def _corner(seed=0, n=20000):
    rng = np.random.default_rng(seed)
    d = np.array([0.2, -0.56, 0.8])
    d /= np.linalg.norm(d)
    on_floor = rng.uniform(size=n) < 0.6
    u, v = rng.uniform(0, 2, n), rng.uniform(0, 1.5, n)
    pts = np.where(on_floor[:, None], np.c_[u, v, np.zeros(n)], np.c_[u, np.zeros(n), v])
    nrm = np.where(on_floor[:, None], [0, 0, 1.0], [0, -1.0, 0])
    lit = ~(on_floor & (np.abs(pts[:, 0] - 1.0) < 0.25) & (pts[:, 1] < 0.8))  # a shadow strip on the floor
    albedo = np.where(on_floor, 0.5, 0.15) * rng.lognormal(0, 0.15, n)
    r_true = 3.0
    cos_v = np.clip(nrm @ d, 0, None) * lit
    y = np.log(albedo * (1 + r_true * cos_v))
    return pts, nrm, y, cos_v, r_true


def test_one_orientation_per_cell_gives_the_true_ratio_and_cubes_alone_do_not():
    pts, nrm, y, cos_v, r_true = _corner()
    frac = EstimateConfig().cell_fraction
    assert EstimateConfig().search_cells == "normal"
    r_space = _Fit(y, cells(pts, frac), nrm, 0.15).solve(cos_v, g_free=False)[0]
    r_normal = _Fit(y, normal_cells(pts, nrm, frac), nrm, 0.15).solve(cos_v, g_free=False)[0]
    assert r_normal == pytest.approx(r_true, rel=0.05)
    assert r_space < 0.9 * r_true  # the junction's albedo step read as the key's cosine
