"""Focal length of a video from another camera: calibrated on 2D-3D matches of a few frames against the map."""

from __future__ import annotations

import logging

import numpy as np

from ..camera import Camera
from .features import MapMatcher, match_to_map, to_gray
from .map import TrackingMap
from .pnp import solve_pnp
from .tracker import TrackerConfig

log = logging.getLogger(__name__)


def estimate_focal(
    tmap: TrackingMap, frames: list[np.ndarray], camera: Camera, min_inliers: int = 50, iterations: int = 3
) -> tuple[Camera, dict]:
    """`camera` with its focal length (fx = fy x its aspect) fitted to `frames`, principal point and
    distortion kept. Returns (camera, info); the initial camera when too few frames localise.

    Each frame is matched by SIFT against the whole map; the PnP inliers of all frames feed one
    cv2.calibrateCamera that frees only the focal length; inliers are reselected with the new focal and
    the fit repeated.
    """
    import cv2

    h, w = to_gray(frames[0]).shape
    camera = camera.scaled_to(w, h, "the initial intrinsics")
    cfg = TrackerConfig()
    matcher = MapMatcher(tmap.obs_desc, tmap.obs_point)
    matches = []
    for rgb in frames:
        xy, pid = match_to_map(to_gray(rgb), matcher, cfg.sift_features, cfg.sift_max_side, cfg.ratio)
        if len(pid) >= min_inliers:
            matches.append((tmap.points_xyz[pid], xy))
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
            log.warning("focal estimation: only %d frames localised; keeping f = %.1f px", len(obj), f0)
            return camera, info
        flags = (
            cv2.CALIB_USE_INTRINSIC_GUESS
            | cv2.CALIB_FIX_PRINCIPAL_POINT
            | cv2.CALIB_FIX_ASPECT_RATIO
            | cv2.CALIB_ZERO_TANGENT_DIST
            | cv2.CALIB_FIX_K1
            | cv2.CALIB_FIX_K2
            | cv2.CALIB_FIX_K3
        )
        d = np.zeros(5)
        d[:4] = fitted.dist
        rms, K_cv, _, _, _ = cv2.calibrateCamera(obj, img, (w, h), fitted.K_opencv, d, flags=flags)
        if not (0.5 < K_cv[0, 0] / f0 < 2.0):
            log.warning("focal estimation gave f = %.1f px (from %.1f); keeping the initial one", K_cv[0, 0], f0)
            return camera, info
        fitted = fitted.with_focal(float(K_cv[0, 0]), float(K_cv[1, 1]))  # principal point was held fixed
        info.update(frames_used=len(obj), focal_px=fitted.fx, rms_px=float(rms))
    log.info(
        "focal length estimated on %d frames: %.1f px (initial %.1f), rms %.2f px",
        info["frames_used"],
        fitted.fx,
        f0,
        info["rms_px"],
    )
    return fitted, info
