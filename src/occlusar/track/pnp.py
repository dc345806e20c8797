"""Camera pose from 2D-3D correspondences: RANSAC PnP with Levenberg-Marquardt refinement, and projection.

Pixel positions here are OpenCV's (top-left pixel centre at (0, 0)), the convention cv2 works in; the
camera's K is taken as `Camera.K_opencv`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..geometry import se3
from .median import median


@dataclass
class PnPSolution:
    """cam_from_world (4, 4) world -> camera (OpenCV axes); inliers (N,) bool over the input
    correspondences; rms: their reprojection error (px); depth: their median depth (world units)."""

    cam_from_world: np.ndarray
    inliers: np.ndarray
    rms: float
    depth: float


def project(camera: Camera, cam_from_world: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV pixels (N, 2) and depths (N,) of world points X (N, 3), the camera's distortion applied."""
    import cv2

    if len(X) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    z = X @ R[2] + t[2]
    rvec = cv2.Rodrigues(R)[0]
    uv = cv2.projectPoints(
        np.ascontiguousarray(X, np.float64), rvec, t.astype(np.float64), camera.K_opencv, camera.dist_array
    )[0]
    return uv.reshape(-1, 2), z


def refine_robust(
    camera: Camera,
    X: np.ndarray,
    xy: np.ndarray,
    cam_from_world: np.ndarray,
    scale_px: float,
    sigma: np.ndarray | None = None,
    iters: int = 5,
) -> np.ndarray:
    """cam_from_world (4, 4) refined by iteratively reweighted Gauss-Newton on X (N, 3) world points seen at
    xy (N, 2) OpenCV pixels, all inliers.

    Each correspondence weighs 1 / sigma_i^2 (`sigma` (N,) px: its expected error, e.g. larger for a map
    point its photos disagree on; None = all equal), times a Huber weight of scale `scale_px` (0 = none): one
    off by r > scale_px weighs scale_px / r, so the few inliers several pixels off (a KLT track slipping along
    an edge, a point on an occluding contour) no longer pull the pose as much as their square."""
    import cv2

    K, dist = camera.K_opencv, camera.dist_array
    X = np.ascontiguousarray(X, np.float64)
    rvec = cv2.Rodrigues(cam_from_world[:3, :3])[0].ravel()
    tvec = cam_from_world[:3, 3].astype(np.float64).copy()
    for _ in range(iters):
        uv, J = cv2.projectPoints(X, rvec, tvec, K, dist)
        r = (uv.reshape(-1, 2) - xy).ravel()  # (2N,) x0, y0, x1, ...
        J = J[:, :6]  # d(uv) / d(rvec, tvec)
        e = np.linalg.norm(r.reshape(-1, 2), axis=1)
        w = np.ones(len(e)) if scale_px <= 0 else np.minimum(1.0, scale_px / np.maximum(e, 1e-12))
        w = np.repeat(w if sigma is None else w / sigma**2, 2)
        H = J.T @ (J * w[:, None])
        step = np.linalg.solve(H + 1e-9 * np.trace(H) * np.eye(6), -(J.T @ (w * r)))
        rvec, tvec = rvec + step[:3], tvec + step[3:]
        if np.abs(step).max() < 1e-10:
            break
    return se3(cv2.Rodrigues(rvec)[0], tvec)


def solve_pnp(
    camera: Camera,
    X: np.ndarray,
    xy: np.ndarray,
    thr: float,
    ransac_iters: int = 1000,
    robust_px: float = 0.0,
    sigma: np.ndarray | None = None,
) -> PnPSolution | None:
    """Pose of the camera seeing world points X (N, 3) at OpenCV pixels xy (N, 2).

    RANSAC over SQPnP hypotheses (inlier threshold `thr` px), then two rounds of LM refinement on the
    inliers, reselected after each, and with `robust_px` > 0 or `sigma` (N,) px given a last weighted
    refinement on them (`refine_robust`); None with fewer than 6 inliers.
    """
    import cv2

    if len(X) < 6:
        return None
    K, dist = camera.K_opencv, camera.dist_array
    X = np.ascontiguousarray(X, np.float64)
    x = np.ascontiguousarray(xy, np.float64).reshape(-1, 1, 2)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        X, x, K, dist, iterationsCount=ransac_iters, reprojectionError=thr, confidence=0.999, flags=cv2.SOLVEPNP_SQPNP
    )
    if not ok or inl is None or len(inl) < 6:
        return None
    mask = np.zeros(len(X), bool)
    mask[inl.ravel()] = True
    for _ in range(2):
        rvec, tvec = cv2.solvePnPRefineLM(X[mask], x[mask], K, dist, rvec, tvec)
        cfw = se3(cv2.Rodrigues(rvec)[0], tvec.ravel())
        uv, z = project(camera, cfw, X)
        err = np.linalg.norm(uv - x.reshape(-1, 2), axis=1)
        mask = (err < thr) & (z > 0)
        if mask.sum() < 6:
            return None
    if robust_px > 0 or sigma is not None:
        cfw = refine_robust(
            camera,
            X[mask],
            x.reshape(-1, 2)[mask],
            cfw,
            robust_px,
            None if sigma is None else np.asarray(sigma, np.float64)[mask],
        )
        uv, z = project(camera, cfw, X)
        err = np.linalg.norm(uv - x.reshape(-1, 2), axis=1)
    return PnPSolution(cfw, mask, float(np.sqrt(np.mean(err[mask] ** 2))), float(median(z[mask])))
