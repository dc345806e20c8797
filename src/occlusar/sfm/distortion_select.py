"""Lens distortion kept only where the photos need it.

The mapper refines each camera's distortion terms (SIMPLE_RADIAL's k1, ...) freely. On photos without
distortion (a rendered scene, a corrected or long lens) the term does not vanish: it takes up a small share
of the other errors (feature localisation, the focal length, the structure) and bends the cameras a little,
which shows in a dense mesh at the millimetre level. The reprojection error alone does not tell a real lens
from such a term: a bundle adjustment bends the structure to absorb a small radial distortion (a real k1 of
1.6 px at the border of a seeded synthetic model reprojects as well held at 0), so the size of the
distortion in pixels decides first.

After mapping (and the principal point decision) the terms are dropped when both

- the distortion they describe is within a few times the measurement noise everywhere in the photo: the
  largest shift of a pixel of the image border against the pinhole of the same focal length and principal
  point is at most `max_shift_sigma` (3) x the noise of one coordinate (from the mapper's mean reprojection
  error). A real lens moves its corners by pixels to tens of pixels (Sceaux's k1 -0.156: 59 px at 1416 px);
  a term fitted to distortion-free photos by a few tenths of a pixel, up to about 2 x the noise;
- and it does not explain the observations: two global bundle adjustments from the same start and with
  the same robust loss, one with the terms free and one with them at 0, differ in mean reprojection error
  by less than `min_error_drop` (the relative drop the principal point must earn).

The cheap test first: a term larger than that costs no adjustment, and the mapper's model is returned
untouched whenever the terms are kept; when dropped, the adjustment with the terms at 0 is.

`mode` "on" keeps the mapper's distortion without a test, "off" always holds it at 0.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from . import colmap_adapter as colmap

log = logging.getLogger(__name__)

MODES = ("auto", "on", "off")

# mean length of a 2D isotropic Gaussian error vector = sigma * sqrt(pi / 2)
_RAYLEIGH_MEAN = math.sqrt(math.pi / 2)


@dataclass(frozen=True)
class DistortionRule:
    """Thresholds of the decision (auto mode)."""

    max_shift_sigma: float = 3.0
    """Largest shift of a border pixel by the terms, in units of the noise of one coordinate, that may drop them
    (up to it the adjustments decide: a term fitted to distortion-free photos reaches about 2 noise)."""
    min_error_drop: float = 0.005
    """Relative drop of the mean reprojection error, free terms against terms at 0, that keeps them."""


@dataclass(frozen=True)
class DistortionResult:
    reconstruction: object
    """The model to keep: the input itself (untouched) when the distortion is kept, else the adjustment with
    every camera's distortion terms at 0."""
    stats: dict
    """mode, kept (bool), reason, sigma0_px (noise of one coordinate), cameras ({id: {"model", "extra_params":
    the mapper's terms, "border_shift_px"}}), error_free_px, error_zero_px (mean reprojection errors of the
    two adjustments; absent when none ran)."""


def border_shift_px(cam, samples: int = 16) -> float:
    """Largest distance (px) between a pixel of the image border of pycolmap camera `cam` and where the
    pinhole camera of the same focal length and principal point puts the same ray: 0 without distortion."""
    w, h = float(cam.width), float(cam.height)
    t = np.linspace(0.0, 1.0, samples)
    edge = np.concatenate(
        [np.c_[t * w, np.zeros_like(t)], np.c_[t * w, np.full_like(t, h)], np.c_[np.zeros_like(t), t * h]]
        + [np.c_[np.full_like(t, w), t * h]]
    )
    xy = np.asarray(cam.cam_from_img(edge), float)
    if not np.all(np.isfinite(xy)):
        return math.inf
    pin = xy * [cam.focal_length_x, cam.focal_length_y] + [cam.principal_point_x, cam.principal_point_y]
    return float(np.linalg.norm(pin - edge, axis=1).max())


def extra_params(rec) -> dict[int, dict]:
    """{camera_id: {"model", "extra_params": [...], "border_shift_px"}} of the cameras with registered photos."""
    used = {int(rec.images[i].camera_id) for i in rec.reg_image_ids()}
    out = {}
    for cid, cam in rec.cameras.items():
        if int(cid) in used:
            idx = list(cam.extra_params_idxs())
            out[int(cid)] = {
                "model": str(cam.model.name),
                "extra_params": [float(cam.params[i]) for i in idx],
                "border_shift_px": border_shift_px(cam) if idx else 0.0,
            }
    return out


def decide(error_free_px: float, error_zero_px: float, rule: DistortionRule) -> str | None:
    """Why the distortion terms are dropped on the two adjustments' mean reprojection errors, or None to keep."""
    if not error_free_px < (1.0 - rule.min_error_drop) * error_zero_px:
        drop = 1.0 - error_free_px / error_zero_px if error_zero_px > 0 else 0.0
        return (
            f"the terms lower the reprojection error by {drop:.2%} ({error_zero_px:.4f} -> {error_free_px:.4f} px), "
            f"under {rule.min_error_drop:.1%}"
        )
    return None


def select_distortion(
    rec,
    mode: str = "auto",
    refine_principal_point: bool = False,
    rule: DistortionRule = DistortionRule(),
    free_fit=None,
) -> DistortionResult:
    """Keep or drop the distortion terms of the mapper's model `rec` (pycolmap.Reconstruction); see the module
    docstring. `refine_principal_point`: whether both adjustments free the principal point (as the principal
    point decision left it). `free_fit`: `colmap.global_bundle_adjustment(rec, refine_principal_point)`
    where it was already made (the principal point test's adjustment with the point held, from this `rec`),
    used instead of the same adjustment again (at 300 photos one global adjustment is about 5 s). `rec`
    itself is never changed."""
    if mode not in MODES:
        raise ValueError(f"distortion mode {mode!r} not in {MODES}")
    cams = extra_params(rec)
    stats: dict = {"mode": mode, "kept": True, "reason": None, "cameras": {str(k): v for k, v in cams.items()}}
    if mode == "on":
        stats["reason"] = "on"
        return DistortionResult(rec, stats)
    if not any(np.any(np.asarray(c["extra_params"]) != 0.0) for c in cams.values()):
        stats["reason"] = "no distortion terms" if not any(c["extra_params"] for c in cams.values()) else "all 0"
        return DistortionResult(rec, stats)
    sigma0 = float(rec.compute_mean_reprojection_error()) / _RAYLEIGH_MEAN
    stats["sigma0_px"] = sigma0
    if mode == "auto":  # the cheap test first: a visible distortion costs no adjustment
        shift = max(c["border_shift_px"] for c in cams.values())
        if not shift <= rule.max_shift_sigma * sigma0:
            stats["reason"] = (
                f"the terms shift the image border by up to {shift:.2f} px, over the noise {sigma0:.2f} px"
            )
            return DistortionResult(rec, stats)
    try:
        zero = colmap.global_bundle_adjustment(rec, refine_principal_point, zero_extra_params=True)
        if mode == "off":
            stats.update(kept=False, reason="off", error_zero_px=zero.mean_reprojection_error_px)
            return DistortionResult(zero.reconstruction, stats)
        free = free_fit if free_fit is not None else colmap.global_bundle_adjustment(rec, refine_principal_point)
    except (ValueError, RuntimeError) as e:  # a failed check inside COLMAP: the mapper's model stands
        log.warning("distortion test failed (%s); kept the mapper's model", e)
        stats["reason"] = f"the adjustment failed: {e}"
        return DistortionResult(rec, stats)
    stats.update(error_free_px=free.mean_reprojection_error_px, error_zero_px=zero.mean_reprojection_error_px)
    if not (free.usable and zero.usable):
        stats["reason"] = "an adjustment failed"
        return DistortionResult(rec, stats)
    why = decide(free.mean_reprojection_error_px, zero.mean_reprojection_error_px, rule)
    if why is None:
        return DistortionResult(rec, stats)
    stats.update(kept=False, reason=why)
    return DistortionResult(zero.reconstruction, stats)


def summary_text(stats: dict | None) -> str:
    """One line: 'kept (k1 -0.158)' or 'held at 0 (the terms lower ... )'."""
    if not stats:
        return "kept"
    terms = "; ".join(
        ", ".join(f"{v:+.3g}" for v in c["extra_params"])
        for c in stats.get("cameras", {}).values()
        if c["extra_params"]
    )
    if stats.get("kept", True):
        return f"kept ({terms})" if terms else "none"
    return f"held at 0 (fitted {terms}: {stats.get('reason')})"
