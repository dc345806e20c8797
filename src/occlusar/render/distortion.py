"""Lens distortion for compositing: pinhole renders warped onto a camera with radial-tangential distortion.

The renderer is a pinhole camera; video frames from a real lens are distorted (OpenCV's k1, k2, p1, p2,
as the tracker estimates them). `LensWarp` renders onto a pinhole "canvas" that covers the whole
distorted frame once undistorted, and resamples each rendered patch into frame pixels with one
bilinear `cv2.remap` per patch. The layers are premultiplied by coverage, so bilinear resampling blends
edges without halos. K is in COLMAP's pixel convention (pixel centre 0.5) like everywhere in occlusar;
OpenCV's functions get `occlusar.camera.opencv_from_colmap(K)`.
"""

from __future__ import annotations

import numpy as np

from ..camera import opencv_from_colmap as _cv_K
from .composite import Occluded


def distort_pixels(K: np.ndarray, dist: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Pinhole pixels (N, 2) -> distorted pixels (N, 2), both OpenCV pixel coordinates (centre 0)."""
    Kc = _cv_K(K)
    k1, k2, p1, p2 = (list(np.asarray(dist, float).ravel()) + [0.0] * 4)[:4]
    x = (uv[:, 0] - Kc[0, 2]) / Kc[0, 0]
    y = (uv[:, 1] - Kc[1, 2]) / Kc[1, 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd * Kc[0, 0] + Kc[0, 2], yd * Kc[1, 1] + Kc[1, 2]], axis=1)


class LensWarp:
    """Pinhole canvas for a distorted camera, and the warp of rendered canvas patches into the frame.

    canvas_K (3, 3, COLMAP convention) and canvas_size (w, h) are what the OcclusionRenderer renders
    with; `warp(patch)` returns the same patch in frame pixels.
    """

    def __init__(self, K: np.ndarray, dist: np.ndarray, width: int, height: int, margin: int = 2):
        import cv2

        self.K, self.dist = np.asarray(K, dtype=np.float64), np.asarray(dist, dtype=np.float64).ravel()[:4]
        self.width, self.height = int(width), int(height)
        u, v = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
        grid = np.stack([u, v], -1).reshape(-1, 1, 2)
        Kc = _cv_K(self.K)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-8)  # the default 5 iterations miss by 0.1 px
        und = cv2.undistortPoints(grid, Kc, self.dist, R=None, P=Kc, criteria=crit).reshape(height, width, 2)
        lo = np.floor(und.reshape(-1, 2).min(0)).astype(int) - margin
        hi = np.ceil(und.reshape(-1, 2).max(0)).astype(int) + margin + 1
        self.offset = lo  # canvas pixel (0, 0) is pinhole pixel `offset`
        self.canvas_size = (int(hi[0] - lo[0]), int(hi[1] - lo[1]))
        self.canvas_K = self.K.copy()
        self.canvas_K[0, 2] -= lo[0]
        self.canvas_K[1, 2] -= lo[1]
        self.map = (und - lo).astype(np.float32)  # per frame pixel: where to sample the canvas

    def _frame_rect(self, roi) -> tuple[int, int, int, int] | None:
        x0, y0, x1, y1 = roi
        t = np.linspace(0.0, 1.0, 17)
        border = (
            np.concatenate(
                [
                    np.stack([x0 + t * (x1 - x0), np.full_like(t, y0)], 1),
                    np.stack([x0 + t * (x1 - x0), np.full_like(t, y1)], 1),
                    np.stack([np.full_like(t, x0), y0 + t * (y1 - y0)], 1),
                    np.stack([np.full_like(t, x1), y0 + t * (y1 - y0)], 1),
                ]
            )
            - 0.5
            + self.offset
        )
        d = distort_pixels(self.K, self.dist, border)
        fx0, fy0 = np.floor(d.min(0)).astype(int) - 2
        fx1, fy1 = np.ceil(d.max(0)).astype(int) + 3
        fx0, fy0, fx1, fy1 = max(fx0, 0), max(fy0, 0), min(fx1, self.width), min(fy1, self.height)
        return (fx0, fy0, fx1, fy1) if fx1 > fx0 and fy1 > fy0 else None

    def warp(self, patch: Occluded) -> Occluded | None:
        """The canvas patch resampled into frame pixels (premultiplied, bilinear); None if off the frame."""
        import cv2

        rect = self._frame_rect(patch.roi)
        if rect is None:
            return None
        fx0, fy0, fx1, fy1 = rect
        m = self.map[fy0:fy1, fx0:fx1]
        rgba = np.ascontiguousarray(np.dstack([patch.rgb, patch.alpha]))
        mx = (m[..., 0] - np.float32(patch.roi[0])).astype(np.float32)
        my = (m[..., 1] - np.float32(patch.roi[1])).astype(np.float32)
        out = cv2.remap(rgba, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return Occluded(
            rect, np.ascontiguousarray(out[..., :3]), np.ascontiguousarray(out[..., 3]), patch.in_view, patch.render_s
        )
