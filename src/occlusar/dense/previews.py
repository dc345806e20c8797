"""Depth-map previews: colour-mapped PNGs (near = warm, far = cool, unknown = black)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..atomic import atomic_path


def depth_preview(depth: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 BGR colour map of depth (H, W) (0/NaN unknown), robust 2-98 % range."""
    d = np.where(depth > 0, depth, np.nan)
    out = np.zeros(depth.shape + (3,), np.uint8)
    ok = np.isfinite(d)
    if not ok.any():
        return out
    lo, hi = np.percentile(d[ok], [2, 98])
    t = np.clip((d - lo) / max(hi - lo, 1e-9), 0, 1)
    col = cv2.applyColorMap((255 * (1 - np.nan_to_num(t))).astype(np.uint8), cv2.COLORMAP_TURBO)
    out[ok] = col[ok]
    return out


def write_preview(path: Path, depth: np.ndarray) -> Path:
    """Write the preview PNG of a depth map atomically; returns the path."""
    with atomic_path(path) as tmp:
        ok, buf = cv2.imencode(".png", depth_preview(depth))
        tmp.write_bytes(buf.tobytes())
    return Path(path)
