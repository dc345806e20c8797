"""Per-pixel normals of a depth map, one compiled pass (the depth files' `normals`).

`depth_normals` gives the same float32 values, bit for bit, as the NumPy expression it replaced (the
camera-frame points P from the depth, central differences along u and v, n = dv x du normalised, turned to
face the camera, 0 where undefined): every product, sum and quotient is done in float64 in NumPy's order
(`np.cross`'s terms, `np.linalg.norm`'s and `np.sum`'s reduction over three: x0 + (x1 + x2)), in about a
tenth of its CPU time, without its (H, W, 3) temporaries. It runs twice per view: the depth and the
depth_filter stages both write normals.
"""

from __future__ import annotations

import numba
import numpy as np


def depth_normals(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Normals (H, W, 3) float32, camera frame, facing the camera (0 where depth is unknown, on the border
    and where a neighbour is unknown).

    depth : (H, W) float, NaN or <= 0 = unknown (taken as float32); K : (3, 3) index convention, float64.
    """
    d = np.where(depth > 0, depth, np.nan).astype(np.float32)
    K = np.asarray(K, np.float64)
    return _normals_kernel(d, K[0, 0], K[1, 1], K[0, 2], K[1, 2])


@numba.njit(cache=True)  # no parallel=True: numba's OpenMP layer next to Open3D's crashed Poisson (SIGSEGV)
def _normals_kernel(d, fx, fy, cx, cy):  # pragma: no cover - compiled
    h, w = d.shape
    P = np.empty((h, w, 3))
    for i in range(h):
        v = np.float64(np.float32(i))
        for j in range(w):
            z = np.float64(d[i, j])
            P[i, j, 0] = (np.float64(np.float32(j)) - cx) / fx * z
            P[i, j, 1] = (v - cy) / fy * z
            P[i, j, 2] = z
    out = np.zeros((h, w, 3), np.float32)
    for i in range(1, h - 1):
        for j in range(1, w - 1):
            du0 = P[i, j + 1, 0] - P[i, j - 1, 0]
            du1 = P[i, j + 1, 1] - P[i, j - 1, 1]
            du2 = P[i, j + 1, 2] - P[i, j - 1, 2]
            dv0 = P[i + 1, j, 0] - P[i - 1, j, 0]
            dv1 = P[i + 1, j, 1] - P[i - 1, j, 1]
            dv2 = P[i + 1, j, 2] - P[i - 1, j, 2]
            n0 = dv1 * du2 - dv2 * du1
            n1 = dv2 * du0 - dv0 * du2
            n2 = dv0 * du1 - dv1 * du0
            norm = np.sqrt(n0 * n0 + (n1 * n1 + n2 * n2))
            n0, n1, n2 = n0 / norm, n1 / norm, n2 / norm
            if n0 * P[i, j, 0] + (n1 * P[i, j, 1] + n2 * P[i, j, 2]) > 0:  # must face the camera: n . P < 0
                n0, n1, n2 = -n0, -n1, -n2
            if np.isfinite(n0) and np.isfinite(n1) and np.isfinite(n2):
                out[i, j, 0] = n0
                out[i, j, 1] = n1
                out[i, j, 2] = n2
    return out
