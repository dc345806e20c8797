"""Focal length of a video from another camera: calibrated on 2D-3D matches of a few frames against the map."""

from __future__ import annotations

import logging

import numpy as np

from .features import to_gray
from .map import TrackingMap
from .tracker import Tracker, TrackerConfig

log = logging.getLogger(__name__)


def estimate_focal(tmap: TrackingMap, frames: list[np.ndarray], K0: np.ndarray, dist: np.ndarray,
                   min_inliers: int = 50, iterations: int = 3) -> tuple[np.ndarray, dict]:
    """K (3, 3) with the focal length (fx = fy x aspect of K0) fitted to `frames`, principal point and
    distortion kept; starts from K0 (COLMAP convention). Returns (K, info); K0 when too few frames localise.

    Each frame is relocalised by SIFT against the map; the inliers of all frames feed one
    cv2.calibrateCamera that frees only the focal length; inliers are reselected with the new focal and
    the fit repeated.
    """
    import cv2

    h, w = to_gray(frames[0]).shape
    K = np.asarray(K0, float).copy()
    tr = Tracker(tmap, K, w, h, TrackerConfig(), dist)
    matches = []
    for rgb in frames:
        xy, pid = tr._sift_matches(to_gray(rgb))
        if len(pid) >= min_inliers:
            matches.append((tmap.points_xyz[pid], xy))
    info = {"frames_used": 0, "focal_px": float(K[0, 0]), "initial_focal_px": float(K0[0, 0])}
    for it in range(iterations):
        thr = 8.0 if it == 0 else 3.0
        tr = Tracker(tmap, K, w, h, TrackerConfig(), dist)
        obj, img = [], []
        for X, xy in matches:
            sol = tr._solve(X, xy, thr)
            if sol is not None and sol.inliers.sum() >= min_inliers:
                obj.append(X[sol.inliers].astype(np.float32))
                img.append(xy[sol.inliers].astype(np.float32).reshape(-1, 1, 2))
        if len(obj) < 2:
            log.warning("focal estimation: only %d frames localised; keeping f = %.1f px", len(obj), K0[0, 0])
            return np.asarray(K0, float).copy(), info
        flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_FIX_ASPECT_RATIO
                 | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3)
        Kcv = tr.Kcv.copy()
        d = np.zeros(5)
        d[:4] = dist
        rms, Kcv, _, _, _ = cv2.calibrateCamera(obj, img, (w, h), Kcv, d, flags=flags)
        K_new = Kcv.copy()
        K_new[0, 2], K_new[1, 2] = K[0, 2], K[1, 2]  # back to COLMAP convention (principal point fixed)
        if not (0.5 < K_new[0, 0] / K0[0, 0] < 2.0):
            log.warning("focal estimation gave f = %.1f px (from %.1f); keeping the initial one", K_new[0, 0], K0[0, 0])
            return np.asarray(K0, float).copy(), info
        K = K_new
        info.update(frames_used=len(obj), focal_px=float(K[0, 0]), rms_px=float(rms))
    log.info("focal length estimated on %d frames: %.1f px (initial %.1f), rms %.2f px",
             info["frames_used"], K[0, 0], K0[0, 0], info["rms_px"])
    return K, info
