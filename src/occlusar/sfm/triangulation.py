"""Multi-view triangulation of image measurements with known SfM cameras (markers, ground control points).

Pixels are in COLMAP's convention (centre of the top-left pixel at (0.5, 0.5)) of the workspace's working
copies; cameras are `SparseModel` cameras (distortion undone with OpenCV's iterative undistortion).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import camera_from_colmap, opencv_from_colmap_px
from .model import CameraModel


def normalized_from_pixels(camera: CameraModel, uv: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) of `camera` (COLMAP convention) -> undistorted normalized coordinates (N, 2) = (x/z, y/z)."""
    import cv2

    cam = camera_from_colmap(camera.model, camera.params, camera.width, camera.height)
    uv = np.asarray(uv, float).reshape(-1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)  # default 5 iterations miss by 0.1 px
    und = cv2.undistortPoints(
        opencv_from_colmap_px(uv).reshape(-1, 1, 2), cam.K_opencv, cam.dist_array, R=None, P=None, criteria=crit
    )
    return und.reshape(-1, 2)


@dataclass(frozen=True)
class Triangulated:
    """One triangulated point: position (3,) in the model's frame, per-view reprojection errors (K,) in pixels."""

    xyz: np.ndarray
    errors_px: np.ndarray
    max_ray_angle_deg: float
    """Largest angle between two of its viewing rays (small: poorly conditioned depth)."""


def triangulate(
    normalized: np.ndarray, cam_from_world: np.ndarray, focal_px: np.ndarray | None = None, iterations: int = 10
) -> Triangulated:
    """Point seen at normalized coordinates (K, 2) by cameras cam_from_world (K, 4, 4), K >= 2.

    Linear (DLT) solution refined by Gauss-Newton on the normalized reprojection error. `focal_px` (K,)
    converts the residuals to pixels (1 if not given).
    """
    x = np.asarray(normalized, float).reshape(-1, 2)
    P = np.asarray(cam_from_world, float)[:, :3, :4]
    A = np.concatenate([x[:, :1] * P[:, 2] - P[:, 0], x[:, 1:2] * P[:, 2] - P[:, 1]])
    A /= np.linalg.norm(A, axis=1, keepdims=True)
    X = np.linalg.svd(A)[2][-1]
    X = X[:3] / X[3]
    for _ in range(iterations):
        Xc = np.einsum("kij,j->ki", P[:, :, :3], X) + P[:, :, 3]
        r = (Xc[:, :2] / Xc[:, 2:3] - x).ravel()
        z = Xc[:, 2]
        J = np.empty((len(x), 2, 3))
        for a in range(2):  # d(Xc_a / z)/dX = (R_a - (Xc_a / z) R_2) / z
            J[:, a] = (P[:, a, :3] - (Xc[:, a] / z)[:, None] * P[:, 2, :3]) / z[:, None]
        J = J.reshape(-1, 3)
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        X = X + step
        if np.linalg.norm(step) < 1e-12 * max(1.0, np.linalg.norm(X)):
            break
    Xc = np.einsum("kij,j->ki", P[:, :, :3], X) + P[:, :, 3]
    err = np.linalg.norm(Xc[:, :2] / Xc[:, 2:3] - x, axis=1)
    f = np.ones(len(x)) if focal_px is None else np.asarray(focal_px, float)
    centres = -np.einsum("kji,kj->ki", P[:, :, :3], P[:, :, 3])
    rays = X - centres
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    cos = np.clip(rays @ rays.T, -1.0, 1.0)
    return Triangulated(X, err * f, float(np.degrees(np.arccos(cos.min()))))
