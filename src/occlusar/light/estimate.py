"""Estimate the scene's light from photos of it and its mesh: ambient SH plus a key light, or ambient only.

Observations are surface points seen in the photos: linear radiance (N, 3) (EXIF exposure divided out),
point (N, 3) and unit normal (N, 3) turned towards the camera, world frame. Their model is

    radiance = albedo x A x (1 + g . n + r x max(0, n . l) x V_l(p))      (per channel for A, g, r)

with the albedo unknown per point. Albedo is taken as shared within small cells of space split by the
normal's dominant axis (`normal_cells`): a cell's log albedo is the mean log residual of its points, so what
fits the light is how radiance changes inside a cell: across the edges of cast shadows (V_l: shadow rays
towards l against the mesh) and with the normal on curved surfaces (the key's cosine). Cells of space alone
would also hold the places where one surface meets another, whose albedos differ, and the key's cosine
would be fitted to that albedo step. The search fits a uniform ambient; once the key is found, the ambient's
gradient g over the normal (SH order 1) and the key's ratio are fitted together on cells split by normal
direction too: a cell's normals change mostly where one object meets another, whose albedos differ, so
with mixed normals a gradient is confounded with albedo (it came out with the wrong sign on generated
scenes); with one normal per cell what remains is the cast shadows, whose depth at each orientation, key
over ambient(n), separates the two; its vertical part is bounded below at 0 (an ambient no brighter from below than
from above). The SH's order-2 coefficients are left at 0. Textured surfaces vary much more than light does,
so the fit is robust (Huber weights) and the direction is found by search: a grid over the upper half of
the sphere, then a local refinement, then a search of a lamp's position in space.

A key light is claimed only when cast shadows explain the photos: the same model with V = 1 everywhere
(any smooth function of the normal, which also fits a flat or frontal light) must fit clearly worse on the
points the key's shadows darken. The
absolute level is not observable from radiance alone (a dark room brightly lit looks like a bright room
dimly lit): it is fixed by a prior on the albedo (`absolute_level`): by default the brightest surfaces seen
(the geometric mean of the 99.7th-99.95th percentiles of albedo x ambient, about the brightest 0.2 % of the
surface seen) are taken as albedo 0.85 (white paint, paper), which varies less between scenes than the mean
albedo or lower percentiles do; in luminance. The prior assumes that a near-white surface is among those seen,
lit by the same light as the rest; in a room with none the light comes out too dim by their ratio. The ambient's colour is taken as neutral, and
by default the key's as well (`key_colour_weight`); the key's strength is the luminance fit's (the one the
claim and the direction were decided on), not the luminance of per-channel fits: each channel's robust fit
weighs its own texture's edges, their luminance came out 0.93-1.11 x the luminance fit's, and the level's
shading then carried that error, the level taking the opposite one (the brightest surfaces are mostly lit).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from .model import KeyLight, SceneLight, luminance
from .sh import Y00

log = logging.getLogger(__name__)

Visibility = Callable[..., np.ndarray]
"""(key lights (K), index (M,) of observations or None = all) -> (K, M) fraction of each light seen from
those observations' points (shadow rays against the mesh): for a key of size 0 (the searches) one ray, for
a key with a size (the claimed key, in the fit of its ratio and the ambient) its penumbra, as the photos show
it; with hard shadows there the penumbra's points count as wholly lit or shadowed, which dilutes the key."""


@dataclass(frozen=True)
class EstimateConfig:
    """Options of the light estimate."""

    level: str = "bright"
    """How the absolute level is fixed (`absolute_level`): "bright" (a percentile of the albedo) or "mean"."""
    mean_albedo: float = 0.18
    """With level "mean": the assumed mean linear albedo of the photographed surfaces."""
    bright_percentiles: tuple = (99.7, 99.95)
    """With level "bright": the geometric mean of the surfaces' albedo (luminance) at 6 percentiles evenly
    spread over this range (the brightest ~0.2 %: one extreme percentile alone is noisier)..."""
    bright_albedo: float = 0.775
    """...is taken as this: the geometric mean of the value the estimate needs on 35 generated lit scenes
    (synth --light sun and lamp, seeds 0-4, 10-15, 20-24 and 30-32; this estimator's own shading divided
    out), 0.66-0.94, with the final fit below (cells of 0.03, the gradient's horizontal parts pinned). With
    the earlier final fit (cells of 0.02, one equal pull on the gradient) it was 0.82: a weaker upward gradient
    divides less out of the floor's brightest surfaces, and the constant follows the fit it is used with."""
    cell_fraction: float = 0.04
    """Albedo cells of the search and of the claim: cubes of this fraction of the observations' extent
    (diagonal)..."""
    search_cells: str = "normal"
    """...split by the normal's dominant axis and sign ("normal", `normal_cells`) or not ("space"). A cube where
    a wall meets the floor holds two albedos and two orientations, and the key's cosine is then fitted to the
    albedo step as well as to the shadows: such cubes set the key's ratio and direction as much as the cast
    shadows do. On generated rooms with cubes alone, the search put one sun 21 deg too high and one lamp 1.8 m
    above its height, and a sun found within 1 deg came with a ratio that made its shadows 0.3 (log) deeper
    than the photos', so that none of the three was claimed. With one orientation per cell, the shadows and
    the curved surfaces set both."""
    directions: int = 400
    """Candidate key directions on the upper half sphere (Fibonacci grid) in the search."""
    min_gain: float = 0.25
    """A key light is claimed when, on the points its cast shadows darken, shadows lower the robust residual
    by at least this fraction..."""
    min_ratio: float = 0.25
    """...and its light is at least this fraction of the ambient's (luminance, facing it)."""
    lamp_gain: float = 0.01
    """A point light replaces the directional one when it lowers the residual by this fraction more."""
    lamp_directions: int = 100
    """Lamp search: candidate directions from the scene centre (Fibonacci grid on the upper half sphere)..."""
    lamp_distances: tuple = (0.45, 0.65, 0.9, 1.25, 1.8)
    """...at these distances (fractions of the observations' extent), above the scene's top."""
    size_rad: float = 0.02
    """Angular radius given to the key light (soft shadow edges); not estimated."""
    huber: float = 0.15
    """Huber scale of the log-radiance residuals."""
    search_points: int = 12000
    """Observations the direction grid search uses (a random subset; the refinement uses all)."""
    final_cell_fraction: float = 0.03
    """Cells of the final fit of ratio and ambient gradient (split by normal direction as well). At 0.02 a
    cell across a shadow's edge held few points on each side, and texture that happened to change where the
    shadow fell read as a shallower shadow (on one generated room's back wall, a key 0.7 of the truth)."""
    gradient_ridge: float | tuple = (0.01, 0.01, 3e-5)
    """Pull of the ambient gradient towards 0 in that fit, per unit weight of the observations: one value, or
    one per axis (x, y, z). The horizontal parts are pinned and the vertical part is almost free: the
    shadows' depth on the floor and on the walls tells only how much brighter the ambient is on one than on
    the other, and one equal pull splits that between a vertical and a horizontal gradient (a weaker key
    over a weaker, tilted gradient)."""
    min_gradient_agreement: float = 0.75
    """That fit is kept when its key ratio is at least this fraction of the search's."""
    key_colour_weight: float = 0.0
    """The key's colour relative to the ambient's (its per-channel ratios over their luminance, one fit per
    channel) is taken to this power: 1 keeps the fits' colour, 0.5 goes halfway in log, 0 gives the key the
    ambient's colour (both neutral: a white-balanced camera's view). Each channel's fit reads its own texture's
    edges: on 36 generated lit scenes the key's red and blue over the truth's came out 0.79-1.26 and 0.77-1.41
    (rms log 0.11 and 0.13), and a coloured object's luminance follows its dominant channel. Scored through
    the composite on 18 of them (luminance error within 8 %): 1 gives 9, 0.5 12, 0 14."""
    key_strength: str = "luminance"
    """The key's ratio to the ambient written out and used by the level: "luminance", the luminance fit's (the
    final fit, the one the claim and the direction were decided on), or "channels", the luminance of the three
    per-channel fits' ratios (until the twelfth round). On 36 generated lit scenes the first is 0.966 x the
    truth's in the median with std(log) 0.095, the second 0.977 x with 0.117; on a scene of saturated
    per-cell colours under a coloured key (the single-ratio model of luminance is then only approximate) the
    first reads weaker."""
    min_vertical_gradient: float | None = 0.0
    """Lower bound on the vertical part of that gradient (None: unbounded): the ambient is taken as no
    brighter from below than from above (sky, ceiling and windows above; the floor's bounce below). Where few
    shadows fall on upright surfaces, the gradient is set by the cosine's variation inside wholly lit cells
    (walls' relief, curved objects), whose textures can pull it below 0; with only the floor's shadows left,
    r / (1 + g_z) is what is measured, and a negative g_z then takes a weaker key over a brighter level
    (on one generated room g_z came out -0.13 against the truth's +0.30, the key 0.66 x the truth and the
    level 1.37 x)."""


def cells(points: np.ndarray, fraction: float) -> np.ndarray:
    """(N,) int cell index of points (N, 3): cubes of `fraction` of the points' bounding-box diagonal."""
    lo, hi = np.percentile(points, 1, axis=0), np.percentile(points, 99, axis=0)
    size = max(float(np.linalg.norm(hi - lo)) * fraction, 1e-9)
    q = np.floor((points - lo) / size).astype(np.int64)
    _, idx = np.unique(q, axis=0, return_inverse=True)
    return idx.reshape(-1)


def normal_cells(points: np.ndarray, normals: np.ndarray, fraction: float) -> np.ndarray:
    """(N,) int cells of space (`cells`) split by the normal's dominant axis and sign (6 bins)."""
    a = np.argmax(np.abs(normals), axis=1)
    b = 2 * a + (normals[np.arange(len(normals)), a] > 0)
    _, idx = np.unique(np.c_[cells(points, fraction), b], axis=0, return_inverse=True)
    return idx.reshape(-1)


def fibonacci_hemisphere(n: int, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(n, 3) unit directions spread evenly over the half sphere around `up` (z up), elevation > 5 degrees."""
    k = np.arange(n) + 0.5
    z = np.sin(np.radians(5)) + (1 - np.sin(np.radians(5))) * k / n
    a = k * 2.399963229728653
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(a), r * np.sin(a), z], 1)


class _Fit:
    """Robust least squares of y = log radiance (N,) with a free offset per cell."""

    def __init__(self, y: np.ndarray, cell: np.ndarray, normals: np.ndarray, huber: float):
        self.y, self.cell, self.n, self.huber = y, cell, normals, huber
        self.n_cells = int(cell.max()) + 1 if len(cell) else 0
        self.w = np.ones(len(y))
        self.g_ridge: float | tuple = 0.0  # per unit weight, one value or one per axis (x, y, z)
        self.g_min_z: float | None = None  # lower bound on g's vertical part (projected Gauss-Newton)

    def _demean(self, v: np.ndarray, w: np.ndarray, idx: np.ndarray | None = None, counts=None) -> np.ndarray:
        """v less its weighted mean per cell, for v and w (N,) or (K, N) (K fits side by side, each its own
        cells, `idx` (K N,) = cell + n_cells x k: one bincount over K x n_cells bins adds each bin's values in
        the same order as K calls). `counts`: the bincount of w over those bins, when already made."""
        if v.ndim == 1:
            s = np.bincount(self.cell, v * w, self.n_cells)
            c = np.bincount(self.cell, w, self.n_cells)
            return v - (s / np.maximum(c, 1e-12))[self.cell]
        bins = len(v) * self.n_cells
        s = np.bincount(idx, (v * w).reshape(-1), bins)
        c = counts if counts is not None else np.bincount(idx, np.broadcast_to(w, v.shape).reshape(-1), bins)
        return v - (s / np.maximum(c, 1e-12))[idx].reshape(v.shape)

    def _huber_cost(self, r: np.ndarray) -> np.ndarray:
        """Mean Huber loss of residuals r (..., M) over the last axis."""
        a, h = np.abs(r), self.huber
        return np.mean(np.where(a < h, 0.5 * a * a, h * (a - 0.5 * h)), axis=-1)

    def cost(self, shading: np.ndarray, subset: np.ndarray | None = None) -> float:
        """Robust cost (mean Huber loss) of a relative shading (N,) > 0, cell offsets eliminated; over
        `subset` (bool (N,)) of the points only if given."""
        r = self._demean(self.y - np.log(np.maximum(shading, 1e-6)), self.w)
        r = r if subset is None else r[subset]
        return float(self._huber_cost(r)) if len(r) else 0.0

    def solve(self, cos_v: np.ndarray, iters: int = 6, g_free: bool = True) -> tuple[float, np.ndarray, float]:
        """Best key ratio r >= 0 (and, if `g_free`, ambient gradient g (3,)) for the key term cos_v (N,) =
        max(0, n.l) V: Gauss-Newton on log(1 + g.n + r cos_v) with Huber reweighting. Returns (r, g, cost)."""
        return self.solve_many(cos_v[None], iters, g_free)[0]

    def solve_many(
        self, cos_v: np.ndarray, iters: int = 6, g_free: bool = True
    ) -> list[tuple[float, np.ndarray, float]]:
        """`solve` of K candidate key terms cos_v (K, N) side by side, each as if alone (the same operations on
        each row, in the same order: the same values as K calls, in a fraction of their NumPy overhead). The
        weights left in `w` are the last candidate's.

        Sums are element-wise (no BLAS matrix products: those are tiny here, and a threaded BLAS on a busy
        machine spends far longer waking its threads than multiplying)."""
        n_k = len(cos_v)
        r, g = np.ones(n_k), np.zeros((n_k, 3))
        w = np.ones(cos_v.shape)
        idx = (self.cell[None, :] + self.n_cells * np.arange(n_k)[:, None]).reshape(-1)
        bins = n_k * self.n_cells
        counts = np.bincount(idx, w.reshape(-1), bins)  # of the current weights, shared by their demeans
        n0, n1, n2 = (self.n[:, k][None, :] for k in range(3))

        def shading():  # with g fixed at 0, 1 + n.g is exactly 1 and is not computed
            if not g_free:
                return np.maximum(1 + r[:, None] * cos_v, 1e-3)
            return np.maximum(1 + n0 * g[:, :1] + n1 * g[:, 1:2] + n2 * g[:, 2:] + r[:, None] * cos_v, 1e-3)

        for _ in range(iters):
            s = shading()
            res = self._demean(self.y - np.log(s), w, idx, counts)
            a = np.abs(res)
            w = np.where(a < self.huber, 1.0, self.huber / np.maximum(a, 1e-12))
            counts = np.bincount(idx, w.reshape(-1), bins)
            cols = [cos_v / s] + ([nk / s for nk in (n0, n1, n2)] if g_free else [])
            Jd = [self._demean(c, w, idx, counts) for c in cols]
            wJ = [w * j for j in Jd]  # w x Jd_i x Jd_j in that order: the same products as element-wise sums
            k = len(Jd)
            A = np.empty((n_k, k, k))
            for i in range(k):
                for j in range(k):
                    A[:, i, j] = np.sum(wJ[i] * Jd[j], axis=1)
            A += 1e-6 * np.eye(k)
            b = np.stack([np.sum(wJ[i] * res, axis=1) for i in range(k)], 1)
            if g_free:  # a pull of g towards 0 per axis: directions the shadows leave undetermined stay at 0
                lam = np.broadcast_to(np.asarray(self.g_ridge, np.float64), (3,))[None, :] * np.sum(w, axis=1)[:, None]
                A[:, 1:, 1:] += lam[:, :, None] * np.eye(3)
                b[:, 1:] -= lam * g
            step = np.linalg.solve(A, b[:, :, None])[:, :, 0]
            if g_free and self.g_min_z is not None:  # a step below the bound: to the bound, the rest refitted
                low = g[:, 2] + step[:, 3] < self.g_min_z
                if low.any():
                    dz = self.g_min_z - g[low, 2]
                    A2, b2 = A[low].copy(), b[low] - A[low][:, :, 3] * dz[:, None]
                    A2[:, 3, :], A2[:, :, 3], b2[:, 3] = 0.0, 0.0, dz
                    A2[:, 3, 3] = 1.0
                    step[low] = np.linalg.solve(A2, b2[:, :, None])[:, :, 0]
            r = np.clip(r + step[:, 0], 0.0, 50.0)
            if g_free:
                g = g + step[:, 1:]
                for c in range(n_k):  # ambient stays positive
                    g[c] *= min(1.0, 0.9 / max(float(np.linalg.norm(g[c])), 1e-12))
        self.w = w[-1]
        cost = self._huber_cost(self._demean(self.y - np.log(shading()), w, idx, counts))  # shading() >= 1e-3
        return [(float(r[c]), g[c].copy(), float(cost[c])) for c in range(n_k)]


def _cos(normals: np.ndarray, towards: np.ndarray) -> np.ndarray:
    return np.clip(np.sum(normals * towards, axis=-1), 0, None)


def estimate_light(
    radiance: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    visibility: Visibility,
    cfg: EstimateConfig = EstimateConfig(),
) -> SceneLight:
    """The light of observations (radiance (N, 3) linear, points (N, 3), normals (N, 3), world frame, z up).

    `visibility(key)` gives the fraction of a key light seen from each point (shadow rays against the mesh).
    Returns the SceneLight with `stats`: what was tried and how sure the answer is.
    """
    lum = luminance(radiance)
    kept = np.nonzero(lum > 1e-4)[0]  # black pixels say nothing of the light (log radiance)
    radiance, points, normals, lum = radiance[kept], points[kept], normals[kept], lum[kept]
    outer = visibility

    def visibility(keys, idx=None):  # indices into the kept observations -> the caller's
        return outer(keys, kept if idx is None else kept[idx])

    if len(lum) < 200:
        raise ValueError(f"only {len(lum)} usable observations")
    if cfg.key_strength not in ("luminance", "channels"):
        raise ValueError(f"unknown key strength {cfg.key_strength!r}")
    if cfg.search_cells not in ("normal", "space"):
        raise ValueError(f"unknown search cells {cfg.search_cells!r}")
    cell = (
        normal_cells(points, normals, cfg.cell_fraction)
        if cfg.search_cells == "normal"
        else cells(points, cfg.cell_fraction)
    )
    fit = _Fit(np.log(lum), cell, normals, cfg.huber)
    centre = np.median(points, axis=0)
    dirs = fibonacci_hemisphere(cfg.directions)
    sub = np.random.default_rng(0).permutation(len(lum))[: cfg.search_points]  # the grid search's points
    fit_s = _Fit(np.log(lum[sub]), cell[sub], normals[sub], cfg.huber)

    # without cast shadows: the best smooth function of the normal (the baseline a key must beat)
    flat_dirs = dirs[:: max(1, len(dirs) // 60)]
    flat_fits = fit_s.solve_many(np.stack([_cos(normals[sub], d) for d in flat_dirs]), iters=3)
    flat = [(f[2], d) for f, d in zip(flat_fits, flat_dirs)]
    d0 = min(flat, key=lambda t: t[0])[1]
    r0, g0, cost0 = fit.solve(_cos(normals, d0))
    # with cast shadows: search the direction, then refine it
    scored = []
    for b in range(0, len(dirs), 25):  # one cast for 25 directions
        batch = dirs[b : b + 25]
        vis = visibility([KeyLight("directional", tuple(d), size=0.0) for d in batch], sub)
        fits = fit_s.solve_many(np.stack([_cos(normals[sub], d) for d in batch]) * vis, iters=3, g_free=False)
        scored += [(f[2], tuple(d)) for f, d in zip(fits, batch)]
    scored.sort()
    best = _refine_direction(fit, normals, visibility, [np.array(d) for _, d in scored[:3]])
    d_best, (r, g, cost) = best
    # a lamp near the scene casts diverging shadows no direction fits: search its position too
    key_best = KeyLight("directional", tuple(d_best), size=0.0)
    lamp = _search_lamp(fit, fit_s, normals, points, visibility, sub, centre, cfg)
    lamp_gain = 1 - lamp[1][2] / max(cost, 1e-12) if lamp is not None else None
    if lamp is not None and lamp_gain >= cfg.lamp_gain:
        key_best, (r, g, cost) = lamp
    # the evidence: on the points the best key's cast shadows darken, how much better do shadows fit?
    v_best = visibility([key_best])[0]
    cos_best = _cos(normals, key_best.towards(points)) * key_best.falloff(points)
    facing = _cos(normals, key_best.towards(points)) > 0.2
    shadowed = (v_best < 0.5) & facing
    # only cells with a shadow edge tell: a cell wholly in shadow is explained by its albedo offset (a lamp's
    # long shadows hold many such cells, which would dilute the evidence)
    lit_in = np.bincount(cell, (v_best >= 0.5) & facing, fit.n_cells) > 0
    shadowed &= lit_in[cell]
    fit.solve(cos_best * v_best, g_free=False)
    c_with = fit.cost(1 + r * cos_best * v_best, shadowed)
    c_without = fit.cost(1 + np.sum(normals * g0, axis=1) + r0 * _cos(normals, d0), shadowed)
    gain = 1 - c_with / max(c_without, 1e-12) if shadowed.sum() >= 50 else 0.0
    stats = {
        "observations": int(len(lum)),
        "cells": int(fit.n_cells),
        "shadowed_points": int(shadowed.sum()),
        "cost_without_shadows": round(c_without, 6),
        "cost_with_shadows": round(c_with, 6),
        "shadow_gain": round(gain, 4),
        "key_ratio": round(r, 4),
        "best_direction": np.round(d_best, 4).tolist(),
        "direction_spread_deg": _spread_deg(scored, d_best),
        "lamp_gain": None if lamp_gain is None else round(float(lamp_gain), 4),
        "best_lamp": None if lamp is None else np.round(lamp[0].position, 3).tolist(),
    }
    claimed = gain >= cfg.min_gain and r >= cfg.min_ratio
    key = None
    if claimed:
        if key_best.kind == "point":
            size = cfg.size_rad * key_best.reference_distance
            key = replace(key_best, size=size)
        else:
            key = replace(key_best, size=cfg.size_rad)
        cos_v = _cos(normals, key.towards(points)) * key.falloff(points) * visibility([key])[0]
    else:
        r, cos_v = 0.0, np.zeros(len(lum))
    cell_n = normal_cells(points, normals, cfg.final_cell_fraction)
    g = np.zeros(3)
    if key is not None:
        fit_n = _Fit(np.log(lum), cell_n, normals, cfg.huber)
        fit_n.g_ridge = cfg.gradient_ridge
        fit_n.g_min_z = cfg.min_vertical_gradient
        r_n, g_n, _ = fit_n.solve(cos_v, iters=12)
        # a noisy mesh (a reconstruction's normals) leaves its small one-normal cells little to fit: when the
        # key comes out much weaker there than in the search's cells, keep the uniform ambient and the search's
        kept_fit = r_n >= cfg.min_gradient_agreement * r
        if kept_fit:
            r, g = r_n, g_n
        else:
            cell_n = cell
        stats.update(
            key_ratio=round(r, 4),
            ambient_gradient=np.round(g, 4).tolist(),
            gradient_fit="kept" if kept_fit else f"rejected (key {r_n:.2f} x ambient there)",
        )
    light = _absolute(
        radiance,
        normals,
        cos_v,
        cell_n,
        g,
        key,
        cfg,
        np.ones(len(lum)),
        g_free=key is not None and stats.get("gradient_fit") == "kept",
        ratio=r if key is not None and cfg.key_strength == "luminance" else None,
    )
    stats.update(light.stats)
    confidence = float(np.clip(gain / (3 * cfg.min_gain), 0, 1)) if claimed else 0.0
    stats.update(
        key_claimed=bool(claimed),
        confidence=round(confidence, 3),
        key_kind=key.kind if key else None,
        reason=_reason(claimed, gain, r, cfg),
    )
    if key is not None:
        light = SceneLight(
            light.sh,
            (
                KeyLight(
                    key.kind,
                    key.direction,
                    light.keys[0].colour,
                    light.keys[0].intensity,
                    key.position,
                    key.reference_distance,
                    key.size,
                    round(confidence, 3),
                ),
            ),
            light.albedo_scale,
        )
    return SceneLight(light.sh, light.keys, light.albedo_scale, stats).with_relative()


def _reason(claimed: bool, gain: float, r: float, cfg: EstimateConfig) -> str:
    if claimed:
        return f"cast shadows lower the residual by {100 * gain:.1f} % (key {r:.2f} x ambient)"
    if gain < cfg.min_gain:
        return (
            f"no key light: cast shadows lower the residual by only {100 * gain:.1f} % (< {100 * cfg.min_gain:.0f} %)"
        )
    return f"no key light: its best fit is only {r:.2f} x the ambient (< {cfg.min_ratio})"


def _refine_direction(fit: _Fit, normals, visibility, starts: list[np.ndarray], rounds: int = 3):
    """Local pattern search of the key direction around each start (steps 4, 2, 1 degrees); the best
    (direction, (r, g, cost))."""
    best = None
    for d in starts:
        cur = d / np.linalg.norm(d)
        res = fit.solve(
            _cos(normals, cur) * visibility([KeyLight("directional", tuple(cur), size=0.0)])[0], g_free=False
        )
        for step in np.radians([4.0, 2.0, 1.0])[:rounds]:
            improved = True
            while improved:
                improved = False
                u = np.cross(cur, [0, 0, 1.0] if abs(cur[2]) < 0.95 else [1.0, 0, 0])
                u /= np.linalg.norm(u)
                v = np.cross(cur, u)
                cands = [c for c in (cur * np.cos(step) + e * np.sin(step) for e in (u, -u, v, -v)) if c[2] > 0.02]
                if not cands:
                    continue
                vis = visibility([KeyLight("directional", tuple(c), size=0.0) for c in cands])
                fits = fit.solve_many(np.stack([_cos(normals, c) for c in cands]) * vis, g_free=False)
                for cand, rc in zip(cands, fits):
                    if rc[2] < res[2] - 1e-9:
                        cur, res, improved = cand, rc, True
        if best is None or res[2] < best[1][2]:
            best = (cur, res)
    return best


def _spread_deg(scored: list, d_best: np.ndarray) -> float:
    """How sharp the direction is: mean angle (deg) to the best of the 10 best-scoring grid directions."""
    top = np.array([d for _, d in scored[:10]])
    return round(float(np.degrees(np.mean(np.arccos(np.clip(top @ d_best, -1, 1))))), 2)


def _search_lamp(fit: _Fit, fit_s: _Fit, normals, points, visibility, sub, centre, cfg: EstimateConfig):
    """The point light that fits best: a grid of positions (directions from `centre` x distances, above
    the observations' top) scored on the search's points `sub`, the 3 best refined by a pattern search in
    space on all points. (KeyLight (size 0), (r, g, cost)) or None when no position is above the top."""
    extent = float(np.linalg.norm(np.percentile(points, 95, 0) - np.percentile(points, 5, 0)))
    top = np.percentile(points[:, 2], 95)
    ns, ps = normals[sub], points[sub]
    cands = [
        _lamp(centre, centre + extent * f * d)
        for f in cfg.lamp_distances
        for d in fibonacci_hemisphere(cfg.lamp_directions)
        if (centre + extent * f * d)[2] > top
    ]
    if not cands:
        return None
    scored = []
    for b in range(0, len(cands), 25):  # one cast for 25 positions
        batch = cands[b : b + 25]
        cos_v = np.stack([_cos(ns, key.towards(ps)) * key.falloff(ps) for key in batch]) * visibility(batch, sub)
        scored += [(f[2], key) for f, key in zip(fit_s.solve_many(cos_v, iters=3, g_free=False), batch)]
    scored.sort(key=lambda t: t[0])
    best = None
    for _, key in scored[:3]:
        res = _lamp_fit(fit, normals, points, visibility, key)
        pos = np.asarray(key.position, np.float64)
        for step in extent * np.array([0.08, 0.04, 0.02]):
            improved = True
            while improved:
                improved = False
                moves = [pos + step * e for e in np.r_[np.eye(3), -np.eye(3)] if (pos + step * e)[2] > top]
                if not moves:
                    continue
                keys = [_lamp(centre, m) for m in moves]
                cos_v = np.stack([_cos(normals, k.towards(points)) * k.falloff(points) for k in keys])
                fits = fit.solve_many(cos_v * visibility(keys), iters=4, g_free=False)
                for m, k, rc in zip(moves, keys, fits):
                    if rc[2] < res[2] - 1e-9:
                        pos, key, res, improved = m, k, rc, True
        if best is None or res[2] < best[1][2]:
            best = (key, res)
    return best


def _lamp(centre: np.ndarray, position: np.ndarray) -> KeyLight:
    """A point light at `position`, its intensity referred to `centre` (size 0: one shadow ray)."""
    d = np.asarray(position, np.float64) - centre
    dist = float(np.linalg.norm(d))
    return KeyLight("point", tuple(d / dist), position=tuple(position), reference_distance=dist, size=0.0)


def _lamp_fit(fit: _Fit, normals, points, visibility, key: KeyLight):
    v = visibility([key])[0]
    return fit.solve(_cos(normals, key.towards(points)) * key.falloff(points) * v, iters=4, g_free=False)


def _absolute(
    radiance,
    normals,
    cos_v,
    cell,
    g,
    key: KeyLight | None,
    cfg: EstimateConfig,
    w,
    g_free: bool = True,
    ratio: float | None = None,
) -> SceneLight:
    """Per-channel key ratios with the direction fixed, then the absolute level from the brightest albedo.

    radiance (N, 3) linear, normals (N, 3), cos_v (N,) the key's max(0, n.l) x falloff x V, cell (N,) the
    albedo cells, g (3,) the luminance fit's ambient gradient. `ratio`: the luminance fit's key ratio; when
    given, the per-channel ratios become that ratio times their colour to the power `cfg.key_colour_weight`
    (luminance 1), and the level's shading uses it: on generated lit scenes the luminance of the three
    channels' own ratios came out 0.93-1.11 x the luminance fit's, and the level then the other way."""
    ratios, grads = np.zeros(3), np.tile(g, (3, 1))
    if key is not None:
        for c in range(3):
            fc = _Fit(np.log(np.maximum(radiance[:, c], 1e-5)), cell, normals, cfg.huber)
            fc.g_ridge = cfg.gradient_ridge
            fc.g_min_z = cfg.min_vertical_gradient
            ratios[c], grads[c], _ = fc.solve(cos_v, iters=10, g_free=g_free)
        strength = float(luminance(ratios)) if ratio is None else ratio
        if float(luminance(ratios)) > 1e-9 and cfg.key_colour_weight != 1.0:  # the colour damped
            colour = np.maximum(ratios / float(luminance(ratios)), 1e-6) ** cfg.key_colour_weight
            ratios = strength * colour / float(luminance(colour))
        elif ratio is not None and float(luminance(ratios)) > 1e-9:  # the channels' own colour
            ratios = ratios * (ratio / float(luminance(ratios)))
    rel_lum = float(luminance(ratios)) if key is not None else 0.0
    shading = 1 + np.sum(normals * g, axis=1) + rel_lum * cos_v  # luminance shading relative to the ambient's mean
    albedo_times_a = luminance(radiance) / np.maximum(shading, 1e-3)
    inlier = w > 0.5
    sample = albedo_times_a[inlier] if inlier.any() else albedo_times_a
    a = absolute_level(sample, cfg)
    sh = np.zeros((9, 3))
    sh[0] = a / Y00
    for k, axis in zip((3, 1, 2), range(3)):  # Y_11 ~ x, Y_1-1 ~ y, Y_10 ~ z
        sh[k] = a * grads[:, axis] / 0.488603
    keys = ()
    if key is not None:
        k_rgb = a * ratios
        inten = float(k_rgb.max())
        keys = (
            KeyLight(
                key.kind,
                key.direction,
                tuple(np.round(k_rgb / max(inten, 1e-12), 4)),
                inten,
                key.position,
                key.reference_distance,
                key.size,
            ),
        )
    q = np.percentile(sample, LEVEL_PERCENTILES) if len(sample) else np.zeros(len(LEVEL_PERCENTILES))
    stats = {
        "level_rule": cfg.level,
        "level": round(a, 6),
        # the observed albedo x ambient at these percentiles: what any level rule can be fitted on
        "albedo_x_ambient": {
            "mean": round(float(np.mean(sample)) if len(sample) else 0.0, 6),
            **{f"p{p:g}": round(float(v), 6) for p, v in zip(LEVEL_PERCENTILES, q)},
        },
    }
    return SceneLight(sh, keys, level_description(cfg) + "; ambient colour neutral", stats)


LEVEL_PERCENTILES = (50, 75, 90, 95, 98, 99, 99.5, 99.7, 99.8, 99.9, 99.95)
"""Percentiles of the observed albedo x ambient recorded in the stats."""


def absolute_level(albedo_times_a: np.ndarray, cfg: EstimateConfig) -> float:
    """The ambient's mean luminance A from the observations' albedo x A (M,) (luminance, inliers):
    `cfg.level` "mean" takes their mean albedo as `mean_albedo`; "bright" takes the geometric mean of their
    albedo's percentiles over `bright_percentiles` as `bright_albedo` (the brightest surfaces of a scene vary
    less from scene to scene than its mean)."""
    if not len(albedo_times_a):
        return 0.0
    if cfg.level == "bright":
        q = np.percentile(albedo_times_a, np.linspace(*cfg.bright_percentiles, 6))
        return float(np.exp(np.mean(np.log(np.maximum(q, 1e-12))))) / cfg.bright_albedo
    if cfg.level != "mean":
        raise ValueError(f"unknown level rule {cfg.level!r}")
    return float(np.mean(albedo_times_a)) / cfg.mean_albedo


def level_description(cfg: EstimateConfig) -> str:
    """How the absolute level was fixed, in words (SceneLight.albedo_scale)."""
    if cfg.level == "bright":
        lo, hi = cfg.bright_percentiles
        return f"surface albedo {cfg.bright_albedo} at its {lo:g}th-{hi:g}th percentiles (luminance)"
    return f"mean surface albedo {cfg.mean_albedo} (luminance)"
