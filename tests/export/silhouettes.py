"""Silhouette comparison of two renders: IoU and how far apart their edges are (for the Blender round trip)."""

import cv2
import numpy as np

from occlusar.metrics import mask_iou


def edge_pixels(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels of `mask` with a 4-neighbour outside it (the image border counts as outside)."""
    m = np.pad(mask.astype(bool), 1)
    inner = m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    return mask.astype(bool) & ~inner


def edge_offsets(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (px) from every edge pixel of either mask to the nearest edge pixel of the other."""
    ea, eb = edge_pixels(a), edge_pixels(b)
    if not ea.any() or not eb.any():
        return np.array([0.0]) if ea.any() == eb.any() else np.array([np.inf])
    da = cv2.distanceTransform((~eb).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    db = cv2.distanceTransform((~ea).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.concatenate([da[ea], db[eb]])


def compare(a: np.ndarray, b: np.ndarray) -> dict:
    """{"iou", "edge_mean_px", "edge_p99_px", "edge_max_px", "area_px"} of two (H, W) bool masks."""
    d = edge_offsets(a, b)
    both_empty = not a.any() and not b.any()
    return {
        "iou": 1.0 if both_empty else mask_iou(a, b),
        "edge_mean_px": float(d.mean()),
        "edge_p99_px": float(np.percentile(d, 99)),
        "edge_max_px": float(d.max()),
        "area_px": int(a.sum()),
    }
