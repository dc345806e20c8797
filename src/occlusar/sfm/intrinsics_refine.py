"""Principal point refinement after mapping, kept only where the photos constrain it.

COLMAP holds the principal point at the image centre because it is usually ill-conditioned: a common
shift of it is nearly the same as turning every camera a little. Real cameras are offset from the centre
by a few pixels to a few percent of the image, which then shows up as rotation error. After mapping, one
global bundle adjustment with the principal point free and one with it fixed (same robust loss, same start)
are compared; the refined camera is kept when

- the set can separate the principal point from the camera rotations at all: enough photos of the camera,
  looking in directions that differ enough (a shift of the principal point is the same for every photo in
  the camera frame but points a different way in the world when the optical axes differ);
- the shift is plausible (a small share of the image diagonal);
- its uncertainty is small (1-sigma from the BA Hessian scaled by the observed reprojection noise) and the
  shift stands out of it;
- the reprojection error drops against the fixed-point adjustment.

Otherwise the mapper's own model stays untouched. `mode` "on" keeps the refinement whatever the test
says, "off" skips it (no extra adjustment).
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
_MAX_SPREAD_DIRS = 600


@dataclass(frozen=True)
class PrincipalPointRule:
    """Thresholds of the decision (auto mode)."""

    min_images: int = 8
    """Registered photos per camera."""
    min_view_spread_deg: float = 60.0
    """90th percentile of the angles between pairs of optical axes: a facade seen from one side (about 30-60
    degrees) keeps the principal point tied to the rotations; rings and walk-arounds exceed it."""
    max_shift_frac: float = 0.05
    """Largest plausible shift from the image centre, as a share of the image diagonal."""
    max_sigma_frac: float = 0.005
    """Largest 1-sigma axis of the principal point's uncertainty, as a share of the image diagonal."""
    min_significance: float = 3.0
    """Mahalanobis length of the shift under its uncertainty: below it the shift is noise."""
    min_error_drop: float = 0.005
    """Relative drop of the mean reprojection error against the adjustment with the point fixed."""


def view_spread_deg(view_dirs: np.ndarray, q: float = 90.0) -> float:
    """q-th percentile of the angles (degrees) between the pairs of unit optical axes `view_dirs` (n, 3),
    world frame; 0 for fewer than two. A percentile, so that one photo turned away does not make a spread."""
    d = np.asarray(view_dirs, float).reshape(-1, 3)
    if len(d) < 2:
        return 0.0
    if len(d) > _MAX_SPREAD_DIRS:  # the pairwise matrix is n^2: an even subsample keeps the percentile
        d = d[np.linspace(0, len(d) - 1, _MAX_SPREAD_DIRS).astype(int)]
    cos = np.clip(d @ d.T, -1.0, 1.0)
    iu = np.triu_indices(len(d), 1)
    return float(np.percentile(np.degrees(np.arccos(cos[iu])), q))


def camera_figures(before: dict, after: dict, sigma0_px: float) -> dict:
    """Figures of one camera: `before` and `after` are its `colmap.camera_views` / `IntrinsicsFit.cameras`
    entries without and with the free-point adjustment. shift_px (dx, dy) of the principal point, sigma_px
    (largest 1-sigma axis, scaled by the observation noise `sigma0_px` per coordinate), significance
    (Mahalanobis length of the shift), diagonal_px, num_images, view_spread_deg."""
    shift = np.asarray(after["principal_point"], float) - np.asarray(before["principal_point"], float)
    out = {
        "shift_px": [float(shift[0]), float(shift[1])],
        "diagonal_px": float(math.hypot(after["width"], after["height"])),
        "num_images": int(after["num_images"]),
        "view_spread_deg": view_spread_deg(after["view_dirs"]),
        "sigma_px": None,
        "significance": None,
    }
    cov = after.get("pp_cov")
    if cov is not None and np.all(np.isfinite(cov)):
        cov = np.asarray(cov, float) * sigma0_px**2
        ev = np.linalg.eigvalsh(cov)
        if ev.min() > 0:
            out["sigma_px"] = float(math.sqrt(ev.max()))
            out["significance"] = float(math.sqrt(shift @ np.linalg.solve(cov, shift)))
    return out


def precondition(num_images: int, spread_deg: float, rule: PrincipalPointRule) -> str | None:
    """Why the photos of one camera cannot constrain its principal point, or None when they may."""
    if num_images < rule.min_images:
        return f"{num_images} photos, fewer than {rule.min_images}"
    if spread_deg < rule.min_view_spread_deg:
        return f"viewing directions span {spread_deg:.0f} deg, under {rule.min_view_spread_deg:.0f}"
    return None


def decide_shift(cam: dict, rule: PrincipalPointRule) -> str | None:
    """Why the refined principal point of one camera (`camera_figures`) is rejected on its own figures
    (photos, spread, plausibility, uncertainty, significance), or None."""
    why = precondition(cam["num_images"], cam["view_spread_deg"], rule)
    if why:
        return why
    shift = math.hypot(*cam["shift_px"])
    if shift > rule.max_shift_frac * cam["diagonal_px"]:
        return f"shift {shift:.1f} px is implausible (over {rule.max_shift_frac:.0%} of the diagonal)"
    if cam["sigma_px"] is None:
        return "its uncertainty could not be estimated"
    if cam["sigma_px"] > rule.max_sigma_frac * cam["diagonal_px"]:
        return f"uncertain: 1-sigma {cam['sigma_px']:.1f} px"
    if cam["significance"] < rule.min_significance:
        return f"shift {shift:.1f} px is within noise ({cam['significance']:.1f} sigma)"
    return None


def decide_error(error_fixed_px: float, error_free_px: float, rule: PrincipalPointRule) -> str | None:
    """Why the refinement is rejected on the reprojection errors of the two adjustments, or None."""
    if not error_free_px < (1.0 - rule.min_error_drop) * error_fixed_px:
        return f"reprojection error does not drop ({error_fixed_px:.4f} -> {error_free_px:.4f} px)"
    return None


@dataclass(frozen=True)
class PrincipalPointResult:
    reconstruction: object
    """The model to keep: the refined one, or the input itself (untouched) when kept at the centre."""
    stats: dict
    """mode, refined (bool), reason (None when refined in auto), at_centre (the input's point), cameras
    ({id: camera_figures}), error_free_px, error_fixed_px (mean reprojection errors of the two adjustments),
    sigma0_px."""
    fixed: object | None = None
    """The adjustment with the point held (`colmap.IntrinsicsFit`, from the input), where the test made it:
    the distortion test's adjustment with free terms is the same call on the same model."""


def refine_principal_point(
    rec, mode: str = "auto", rule: PrincipalPointRule = PrincipalPointRule()
) -> PrincipalPointResult:
    """Refine the principal point of the mapper's model `rec` (pycolmap.Reconstruction) when `mode` and
    the rule allow; see the module docstring. `rec` itself is never changed."""
    if mode not in MODES:
        raise ValueError(f"refine_principal_point mode {mode!r} not in {MODES}")
    before = colmap.camera_views(rec)
    # known intrinsics (--intrinsics) may hold the point elsewhere: the summary then says "kept as given"
    at_centre = all(
        np.allclose(v["principal_point"], (v["width"] / 2, v["height"] / 2), atol=0.01) for v in before.values()
    )
    stats: dict = {"mode": mode, "refined": False, "reason": None, "cameras": {}, "at_centre": bool(at_centre)}
    if mode == "off":
        stats["reason"] = "off"
        return PrincipalPointResult(rec, stats)
    before = {cid: v for cid, v in before.items() if v["num_images"]}  # cameras of unregistered photos only
    label = (lambda cid, why: why) if len(before) == 1 else (lambda cid, why: f"camera {cid}: {why}")
    if mode == "auto":  # the cheap test first: a set that cannot constrain the point costs no adjustment
        for cid, v in before.items():
            why = precondition(v["num_images"], view_spread_deg(v["view_dirs"]), rule)
            if why:
                stats["reason"] = label(cid, why)
                return PrincipalPointResult(rec, stats)
    try:
        free = colmap.global_bundle_adjustment(rec, refine_principal_point=True, with_covariance=True)
    except (ValueError, RuntimeError) as e:  # a failed check inside COLMAP: the mapper's model stands
        log.warning("principal point refinement failed (%s); kept the mapper's model", e)
        stats["reason"] = f"the adjustment failed: {e}"
        return PrincipalPointResult(rec, stats)
    sigma0 = free.mean_reprojection_error_px / _RAYLEIGH_MEAN
    stats.update(error_free_px=free.mean_reprojection_error_px, sigma0_px=sigma0)
    reasons = [] if free.usable else ["the adjustment failed"]
    for cid, cam in free.cameras.items():
        if cid not in before:
            continue
        fig = stats["cameras"][str(cid)] = camera_figures(before[cid], cam, sigma0)
        why = decide_shift(fig, rule)
        if why:
            reasons.append(label(cid, why))
    fixed = None
    if mode == "auto" and not reasons:
        # the same adjustment with the point fixed: the error drop must come from the point alone
        fixed = colmap.global_bundle_adjustment(rec, refine_principal_point=False)
        stats["error_fixed_px"] = fixed.mean_reprojection_error_px
        why = decide_error(fixed.mean_reprojection_error_px, free.mean_reprojection_error_px, rule)
        if why:
            reasons.append(why)
    if (mode == "on" and free.usable) or not reasons:
        stats["refined"] = True
        stats["reason"] = None if not reasons else "on; auto would keep it: " + "; ".join(reasons)
        return PrincipalPointResult(free.reconstruction, stats, fixed)
    stats["reason"] = "; ".join(reasons)
    return PrincipalPointResult(rec, stats, fixed)


def summary_text(stats: dict | None) -> str:
    """One line for the reconstruct summary: 'refined (+3.1, -2.4 px)' or 'kept at centre (reason)'."""
    if not stats:
        return "kept at centre"
    if stats.get("refined"):
        shifts = ", ".join(
            f"({c['shift_px'][0]:+.1f}, {c['shift_px'][1]:+.1f} px)" for c in stats.get("cameras", {}).values()
        )
        return f"refined {shifts}" + (f" ({stats['reason']})" if stats.get("reason") else "")
    where = "at centre" if stats.get("at_centre", True) else "as given"
    return f"kept {where} ({stats.get('reason') or 'not refined'})"


@dataclass(frozen=True)
class FinalAdjustmentResult:
    reconstruction: object
    """The adjusted model, or the input itself (untouched) when off or when the adjustment failed."""
    stats: dict
    """noise_scale, loss_scale_px (None when off), error_before_px, error_px (mean reprojection errors),
    focal_before / focal_after ({camera id: px}), reason (None when adjusted)."""


def final_adjustment(
    rec, noise_scale: float = 1.0, refine_principal_point: bool = False, zero_extra_params: bool = False
) -> FinalAdjustmentResult:
    """One last global bundle adjustment of `rec` (poses, points, focal, distortion unless held at 0, and the
    principal point when it was refined) with the soft-L1 loss at `noise_scale` x the noise of one coordinate.

    Why: the mapper's own adjustments use a plain squared loss, the decisions above a 1 px soft-L1. The heavy
    tail of the residuals (near-misses the mapper's 4 px filter keeps) then pulls the focal, and with it the
    depth of the whole model, away from where the bulk of the observations put it (figures in docs/dense.md).
    A scale tied to the noise keeps the same reach on photos of any sharpness. `noise_scale` 0 turns it off;
    `rec` is never changed."""
    stats: dict = {"noise_scale": float(noise_scale), "loss_scale_px": None, "reason": None}
    if not noise_scale > 0:
        stats["reason"] = "off"
        return FinalAdjustmentResult(rec, stats)
    before = float(rec.compute_mean_reprojection_error())
    scale = noise_scale * before / _RAYLEIGH_MEAN
    stats.update(loss_scale_px=scale, error_before_px=before, focal_before=_focals(rec))
    try:
        fit = colmap.global_bundle_adjustment(
            rec, refine_principal_point, loss_scale_px=scale, zero_extra_params=zero_extra_params
        )
    except (ValueError, RuntimeError) as e:  # a failed check inside COLMAP: the model before it stands
        log.warning("final adjustment failed (%s); kept the model before it", e)
        stats["reason"] = f"the adjustment failed: {e}"
        return FinalAdjustmentResult(rec, stats)
    if not fit.usable:
        stats["reason"] = "the adjustment failed"
        return FinalAdjustmentResult(rec, stats)
    stats.update(error_px=fit.mean_reprojection_error_px, focal_after=_focals(fit.reconstruction))
    return FinalAdjustmentResult(fit.reconstruction, stats)


def _focals(rec) -> dict[str, float]:
    return {str(cid): float(cam.focal_length_x) for cid, cam in rec.cameras.items()}
