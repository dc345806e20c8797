"""The key-light fit on synthetic observations: a textured floor with blocks casting shadows.

Visibility is computed analytically (axis-aligned boxes), so the test needs no mesh or ray caster.
"""

import numpy as np
import pytest

from occlusar.light.estimate import EstimateConfig, absolute_level, estimate_light, fibonacci_hemisphere
from occlusar.light.model import KeyLight, SceneLight, luminance, shade
from occlusar.light.sh import constant_sh

BOXES = [
    ((-1.0, -0.6, 0.0), (-0.5, -0.1, 0.5)),
    ((0.3, 0.2, 0.0), (0.7, 0.6, 0.8)),
    ((-0.2, 0.9, 0.0), (0.2, 1.2, 0.3)),
]


def _blocked(points, d):
    """(N,) bool: the ray from points along d hits a box (slab test)."""
    hit = np.zeros(len(points), bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo, hi in BOXES:
            t1 = (np.array(lo) - points) / d
            t2 = (np.array(hi) - points) / d
            tmin = np.nanmax(np.minimum(t1, t2), axis=1)
            tmax = np.nanmin(np.maximum(t1, t2), axis=1)
            hit |= tmax > np.maximum(tmin, 1e-6)
    return hit


def _scene(seed=0, n=8000):
    """Points on the floor and on the boxes' tops and sides, normals, a textured albedo per point."""
    rng = np.random.default_rng(seed)
    pts = np.c_[rng.uniform(-2, 2, n), rng.uniform(-1.5, 2, n), np.zeros(n)]
    nrm = np.tile([0, 0, 1.0], (n, 1))
    inside = np.zeros(n, bool)
    for lo, hi in BOXES:
        inside |= np.all((pts[:, :2] > lo[:2]) & (pts[:, :2] < hi[:2]), axis=1)
    pts, nrm = pts[~inside], nrm[~inside]
    extra_p, extra_n = [], []
    for lo, hi in BOXES:  # top and four sides
        lo, hi = np.array(lo), np.array(hi)
        m = 600
        u = rng.uniform(0, 1, (m, 3))
        p = lo + u * (hi - lo)
        for axis, side in ((2, 1), (0, 0), (0, 1), (1, 0), (1, 1)):
            q = p.copy()
            q[:, axis] = hi[axis] if side else lo[axis]
            nn = np.zeros((m, 3))
            nn[:, axis] = 1.0 if side else -1.0
            extra_p.append(q)
            extra_n.append(nn)
    pts = np.concatenate([pts] + extra_p)
    nrm = np.concatenate([nrm] + extra_n)
    albedo = np.clip(rng.lognormal(np.log(0.25), 0.35, (len(pts), 1)) * rng.uniform(0.8, 1.2, (len(pts), 3)), 0, 1)
    return pts, nrm, albedo


def _visibility(points, normals):
    def vis(keys, idx=None):
        p = points if idx is None else points[idx]
        n = normals if idx is None else normals[idx]
        out = []
        for k in keys:
            d = k.towards(p + 1e-4 * n)
            out.append((~_blocked(p + 1e-4 * n, d)).astype(float))
        return np.stack(out)

    return vis


def _observe(light, pts, nrm, albedo):
    vis = _visibility(pts, nrm)(list(light.keys)).T if light.keys else None
    return shade(albedo, nrm, pts, light, vis)


def test_fibonacci_hemisphere_covers_the_upper_half():
    d = fibonacci_hemisphere(300)
    assert np.allclose(np.linalg.norm(d, axis=1), 1) and d[:, 2].min() > 0.05
    assert np.mean(d[:, 0] > 0) == pytest.approx(0.5, abs=0.05)


@pytest.mark.parametrize("direction", [(0.5, -0.4, 0.77), (-0.6, -0.3, 0.74)])
def test_key_direction_and_ratio_recovered(direction):
    pts, nrm, albedo = _scene()
    d = np.array(direction) / np.linalg.norm(direction)
    true = SceneLight(constant_sh([0.25] * 3), (KeyLight("directional", tuple(d), (1.0, 0.9, 0.8), 0.75),))
    rad = _observe(true, pts, nrm, albedo)
    # the per-channel measurement of the key (its colour and strength), as written until the twelfth round: the
    # default gives the key the ambient's colour and the luminance fit's strength
    cfg = EstimateConfig(
        directions=150, search_points=5000, lamp_directions=40, key_colour_weight=1.0, key_strength="channels"
    )
    est = estimate_light(rad, pts, nrm, _visibility(pts, nrm), cfg)
    assert est.stats["key_claimed"], est.stats
    k = est.keys[0]
    assert np.degrees(np.arccos(np.clip(np.dot(k.direction, d), -1, 1))) < 3.0
    assert k.relative_to_ambient == pytest.approx(3.0 * luminance(np.array([1.0, 0.9, 0.8])), rel=0.15)
    assert k.colour[2] < k.colour[0]  # warm key relative to a neutral ambient
    st = est.stats  # how the level was fixed, and the percentiles any level rule needs
    assert st["level_rule"] == "bright" and "99.7th-99.95th percentiles" in est.albedo_scale
    q = st["albedo_x_ambient"]
    assert q["p50"] <= q["p99"] <= q["p99.5"] <= q["p99.7"] <= q["p99.95"]
    assert q["p99.7"] / EstimateConfig().bright_albedo <= st["level"] <= q["p99.95"] / EstimateConfig().bright_albedo


def test_no_key_claimed_without_cast_shadows():
    """A light that shades by the normal only (no shadows: e.g. a big soft source) claims no key."""
    pts, nrm, albedo = _scene(1)
    flat = SceneLight(constant_sh([0.3] * 3))
    rad = albedo * (0.3 + 0.35 * np.clip(nrm @ np.array([0.3, -0.5, 0.81]), 0, None))[:, None]
    est = estimate_light(
        rad, pts, nrm, _visibility(pts, nrm), EstimateConfig(directions=120, search_points=5000, lamp_directions=40)
    )
    assert not est.stats["key_claimed"], est.stats
    assert est.keys == ()
    assert flat.keys == ()


def test_a_near_lamp_is_found_as_a_point_light_at_its_position():
    """A lamp 2.4 m from the blocks casts diverging shadows: the estimate is a point light near it, and a
    sun stays directional."""
    pts, nrm, albedo = _scene(2)
    lamp_at = np.array([1.2, -1.4, 2.0])
    ref = float(np.linalg.norm(lamp_at))
    key = KeyLight("point", tuple(lamp_at / ref), (1.0, 0.95, 0.85), 0.8, tuple(lamp_at), ref)
    rad = _observe(SceneLight(constant_sh([0.25] * 3), (key,)), pts, nrm, albedo)
    cfg = EstimateConfig(directions=150, search_points=5000, lamp_directions=60)
    est = estimate_light(rad, pts, nrm, _visibility(pts, nrm), cfg)
    assert est.stats["key_claimed"] and est.keys[0].kind == "point", est.stats
    assert np.linalg.norm(np.asarray(est.keys[0].position) - lamp_at) < 0.3, est.keys[0].position
    sun = KeyLight("directional", tuple(np.array([0.5, -0.4, 0.77]) / np.linalg.norm([0.5, -0.4, 0.77])), intensity=0.8)
    rad = _observe(SceneLight(constant_sh([0.25] * 3), (sun,)), pts, nrm, albedo)
    assert estimate_light(rad, pts, nrm, _visibility(pts, nrm), cfg).keys[0].kind == "directional"


def test_the_absolute_level_from_the_brightest_surfaces_or_the_mean_albedo():
    """albedo x A of surfaces whose albedo's percentiles 99.7-99.95 average (geometrically) the default
    bright_albedo gives A under the default rule, a single percentile's rule its own, and A x (mean albedo /
    0.18) under the mean rule."""
    rng = np.random.default_rng(3)
    albedo = np.clip(rng.lognormal(np.log(0.3), 0.45, 20000), 0, 1)
    top = np.exp(np.mean(np.log(np.percentile(albedo, np.linspace(99.7, 99.95, 6)))))
    albedo *= EstimateConfig().bright_albedo / top
    A = 0.37
    assert absolute_level(A * albedo, EstimateConfig()) == pytest.approx(A, rel=1e-9)
    one = EstimateConfig(bright_percentiles=(99.5, 99.5), bright_albedo=0.74)
    assert absolute_level(A * albedo, one) == pytest.approx(A * np.percentile(albedo, 99.5) / 0.74, rel=1e-9)
    mean_rule = EstimateConfig(level="mean")
    assert absolute_level(A * albedo, mean_rule) == pytest.approx(A * albedo.mean() / 0.18, rel=1e-9)
    with pytest.raises(ValueError, match="unknown level rule"):
        absolute_level(A * albedo, EstimateConfig(level="grey"))
