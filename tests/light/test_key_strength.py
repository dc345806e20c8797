"""The written key's strength is the luminance fit's, its colour the per-channel fits' damped towards the
ambient's (`estimate._absolute`, `EstimateConfig.key_colour_weight`).

Synthetic one-normal cells with a cast shadow's edge across each, a key 3x the ambient; the red channel's
texture is darker where the shadow falls (a coincidence of texture and shadow), so the red fit alone reads a
deeper shadow and the luminance of the three channels' ratios a stronger key than the luminance fit's.
"""

from dataclasses import replace

import numpy as np
import pytest

from occlusar.light.estimate import EstimateConfig, _absolute, _Fit, absolute_level
from occlusar.light.model import KeyLight, luminance


def _scene(seed=0, per_cell=60, n_cells=90):
    rng = np.random.default_rng(seed)
    faces = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, -1.0, 0]])
    d = np.array([0.5, -0.45, 0.74])
    d /= np.linalg.norm(d)
    nrm = np.repeat(faces[np.arange(n_cells) % 3], per_cell, axis=0)
    cell = np.repeat(np.arange(n_cells), per_cell)
    lit = rng.uniform(0, 1, len(cell)) < 0.5
    cos_v = np.clip(nrm @ d, 0, None) * lit
    albedo = np.repeat(rng.lognormal(np.log(0.3), 0.5, (n_cells, 1)), per_cell, axis=0) * np.ones((1, 3))
    albedo[~lit, 0] *= 0.5  # red texture darker under the shadow
    shading = 1 + 0.3 * nrm[:, 2] + 3.0 * cos_v
    radiance = albedo * shading[:, None] * np.exp(rng.normal(0, 0.02, (len(cell), 3)))
    return radiance, nrm, cos_v, cell, KeyLight("directional", tuple(d), size=0.02)


def _luminance_fit(radiance, nrm, cos_v, cell, cfg):
    fit = _Fit(np.log(luminance(radiance)), cell, nrm, cfg.huber)
    fit.g_ridge, fit.g_min_z = cfg.gradient_ridge, cfg.min_vertical_gradient
    return fit.solve(cos_v, iters=12)[:2]


def _colour(light):
    c = light.keys[0].radiance() / light.ambient_mean
    return c / luminance(c)


def test_the_key_takes_the_luminance_fits_strength_and_the_channels_colour():
    cfg = replace(EstimateConfig(), key_colour_weight=1.0)
    radiance, nrm, cos_v, cell, key = _scene()
    r, g = _luminance_fit(radiance, nrm, cos_v, cell, cfg)
    per_channel = _absolute(radiance, nrm, cos_v, cell, g, key, cfg, np.ones(len(cell)))
    scaled = _absolute(radiance, nrm, cos_v, cell, g, key, cfg, np.ones(len(cell)), ratio=r)
    rel = per_channel.with_relative().keys[0].relative_to_ambient
    assert rel > 1.03 * r  # the precondition: the channels' luminance reads the key stronger
    assert scaled.with_relative().keys[0].relative_to_ambient == pytest.approx(r, rel=1e-3)
    assert scaled.keys[0].colour == pytest.approx(per_channel.keys[0].colour, abs=1e-4)
    # the level's shading uses that strength: the brightest albedo x ambient under 1 + g.n + r cos_v
    sample = luminance(radiance) / (1 + nrm @ g + r * cos_v)
    assert scaled.stats["level"] == pytest.approx(absolute_level(sample, cfg), rel=1e-5)
    assert scaled.stats["level"] > per_channel.stats["level"]


@pytest.mark.parametrize("weight", [0.0, 0.5])
def test_the_keys_colour_is_damped_towards_the_ambients(weight):
    cfg = replace(EstimateConfig(), key_colour_weight=weight)
    radiance, nrm, cos_v, cell, key = _scene()
    r, g = _luminance_fit(radiance, nrm, cos_v, cell, cfg)
    full = _absolute(
        radiance, nrm, cos_v, cell, g, key, replace(cfg, key_colour_weight=1.0), np.ones(len(cell)), ratio=r
    )
    damped = _absolute(radiance, nrm, cos_v, cell, g, key, cfg, np.ones(len(cell)), ratio=r)
    assert _colour(full)[0] > 1.1  # the precondition: the red fit reads a redder key
    expect = _colour(full) ** weight
    assert _colour(damped) == pytest.approx(expect / luminance(expect), rel=1e-3)
    assert damped.with_relative().keys[0].relative_to_ambient == pytest.approx(r, rel=1e-3)


def test_no_key_is_untouched_by_the_ratio():
    cfg = EstimateConfig()
    radiance, nrm, _, cell, _ = _scene(1)
    zero = np.zeros(len(cell))
    a = _absolute(radiance, nrm, zero, cell, np.zeros(3), None, cfg, np.ones(len(cell)))
    b = _absolute(radiance, nrm, zero, cell, np.zeros(3), None, cfg, np.ones(len(cell)), ratio=2.0)
    assert not a.keys and not b.keys
    assert np.array_equal(a.sh, b.sh)
