"""Focal length of a video from another camera: calibrated on 2D-3D matches of a few frames against the map."""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from ..camera import Camera
from .features import map_matcher, match_to_map, to_gray
from .map import TrackingMap
from .pnp import project, solve_pnp
from .tracker import TrackerConfig

log = logging.getLogger(__name__)


def estimate_focal(
    tmap: TrackingMap,
    frames: list[np.ndarray],
    camera: Camera,
    min_inliers: int = 50,
    iterations: int = 6,
    fit_radial: bool = True,
) -> tuple[Camera, dict]:
    """`camera` with its focal length (fx = fy x its aspect) fitted to `frames`, principal point kept, and
    with `fit_radial` its first radial term k1 fitted too. Returns (camera, info); the initial camera when
    too few frames localise.

    Each frame is matched by SIFT against the whole map; the PnP inliers of all frames feed one
    cv2.calibrateCamera that frees the focal length (and k1); inliers are reselected with the new camera and
    the fit repeated until the focal length moves less than 0.05 % (at most `iterations` fits). A real
    lens's barrel or pincushion left out of the model is taken up by the focal length, so k1 is fitted
    with it.
    """
    h, w = to_gray(frames[0]).shape
    return calibrate_focal(
        frame_matches(tmap, frames, min_inliers), camera, (w, h), min_inliers, iterations, fit_radial
    )


def frame_matches(tmap: TrackingMap, frames: list[np.ndarray], min_inliers: int = 50) -> list:
    """[(points (M, 3) map frame, pixels (M, 2) OpenCV convention)] of each frame matched by SIFT against the
    whole map (frames with fewer than `min_inliers` matches left out); independent of the camera."""
    cfg = TrackerConfig()
    matcher = map_matcher(tmap)
    matches = []
    for rgb in frames:
        xy, pid = match_to_map(to_gray(rgb), matcher, cfg.sift_features, cfg.sift_max_side, cfg.ratio)
        if len(pid) >= min_inliers:
            matches.append((tmap.points_xyz[pid], xy))
    return matches


def calibrate_focal(
    matches: list,
    camera: Camera,
    size: tuple[int, int],
    min_inliers: int = 50,
    iterations: int = 6,
    fit_radial: bool = True,
    warn: bool = True,
) -> tuple[Camera, dict]:
    """`estimate_focal` on the `frame_matches` of frames of `size` (width, height), from `camera`; `warn`:
    too few frames localised is a warning (else an info line: one of several starting points)."""
    import cv2

    w, h = size
    camera = camera.scaled_to(w, h, "the initial intrinsics")
    cfg = TrackerConfig()
    f0 = camera.fx
    info = {"frames_used": 0, "focal_px": f0, "initial_focal_px": f0}
    fitted = camera
    for it in range(iterations):
        thr = 8.0 if it == 0 else 3.0
        obj, img = [], []
        for X, xy in matches:
            sol = solve_pnp(fitted, X, xy, thr, cfg.ransac_iters)
            if sol is not None and sol.inliers.sum() >= min_inliers:
                obj.append(X[sol.inliers].astype(np.float32))
                img.append(xy[sol.inliers].astype(np.float32).reshape(-1, 1, 2))
        if len(obj) < 2:
            (log.warning if warn else log.info)(
                "focal estimation: only %d frames localised; keeping f = %.1f px", len(obj), f0
            )
            return camera, info
        radial = fit_radial
        flags = (
            cv2.CALIB_USE_INTRINSIC_GUESS
            | cv2.CALIB_FIX_PRINCIPAL_POINT
            | cv2.CALIB_FIX_ASPECT_RATIO
            | cv2.CALIB_ZERO_TANGENT_DIST
            | (0 if radial else cv2.CALIB_FIX_K1)
            | cv2.CALIB_FIX_K2
            | cv2.CALIB_FIX_K3
        )
        d = np.zeros(5)
        d[:4] = fitted.dist
        rms, K_cv, d_cv, _, _ = cv2.calibrateCamera(obj, img, (w, h), fitted.K_opencv, d, flags=flags)
        if not (0.5 < K_cv[0, 0] / f0 < 2.0):
            log.warning("focal estimation gave f = %.1f px (from %.1f); keeping the initial one", K_cv[0, 0], f0)
            return camera, info
        previous = fitted.fx
        fitted = fitted.with_focal(float(K_cv[0, 0]), float(K_cv[1, 1]))  # principal point was held fixed
        if radial:
            fitted = replace(fitted, dist=(float(d_cv.ravel()[0]), *fitted.dist[1:]))
        info.update(frames_used=len(obj), focal_px=fitted.fx, rms_px=float(rms), k1=fitted.dist[0], fits=it + 1)
        if abs(fitted.fx / previous - 1) < 5e-4:
            break
    info["pinhole_equivalent_px"] = pinhole_equivalent_focal(fitted.fx, fitted.dist[0], (w, h), (fitted.cx, fitted.cy))
    log.info(
        "focal length estimated on %d frames: %.1f px (initial %.1f), k1 %.4f (a pinhole without it: %.1f px), "
        "rms %.2f px",
        info["frames_used"],
        fitted.fx,
        f0,
        fitted.dist[0],
        info["pinhole_equivalent_px"],
        info["rms_px"],
    )
    return fitted, info


def pinhole_equivalent_focal(
    focal: float, k1: float, size: tuple[int, int], principal: tuple[float, float] | None = None, steps: int = 64
) -> float:
    """The focal length (px) of a distortion-free camera that best matches, over the whole frame, a camera of
    `focal` px and first radial term `k1` (pixel grid of `steps` x `steps` over size (w, h), least squares in
    pixels, the same principal point, the frame's centre by default).

    A camera model with a radial term and one without describe a lens with different focal lengths: with
    barrel distortion (k1 < 0) the pinhole that fits best is shorter. Compare a fitted focal length with a
    distortion-free reference (a camera matrix given without distortion) through this, not directly.
    """
    w, h = size
    cx, cy = principal if principal is not None else (w / 2, h / 2)
    u, v = np.meshgrid(np.linspace(0, w, steps), np.linspace(0, h, steps))
    seen = np.stack([u.ravel() - cx, v.ravel() - cy], 1) / focal  # distorted normalised coordinates
    ideal = seen.copy()
    for _ in range(100):  # undistort: ideal (1 + k1 |ideal|^2) = seen
        ideal = seen / (1 + k1 * np.sum(ideal * ideal, 1))[:, None]
    return float(focal * np.sum(ideal * seen) / np.sum(ideal * ideal))


def sweep_focal(matches: list, size: tuple[int, int], grid: np.ndarray, threshold_px: float = 8.0) -> float | None:
    """The focal length of `grid` (px) that best explains the frames' `frame_matches`: PnP under each (principal
    point at the centre, no distortion), scored as MSAC does, sum(min(error, threshold)^2) over every match
    (a frame without a pose counts all its matches at the threshold); None when no frame has a pose.

    A frame with few matches localises only near its true focal length: starting the fit from a fixed
    guess 40 % off, it may find too few inliers and be left out of the fit."""
    w, h = size
    cfg = TrackerConfig()
    best, best_cost = None, np.inf
    for f in grid:
        cam = Camera.from_params(float(f), float(f), w / 2, h / 2, w, h)
        cost, posed = 0.0, 0
        for X, xy in matches:
            sol = solve_pnp(cam, X, xy, threshold_px, cfg.ransac_iters)
            if sol is None:
                cost += len(X) * threshold_px**2
                continue
            uv, _ = project(cam, sol.cam_from_world, X)
            cost += float(np.minimum(np.sum((uv - xy) ** 2, axis=1), threshold_px**2).sum())
            posed += 1
        if posed and cost < best_cost:
            best, best_cost = float(f), cost
    return best
