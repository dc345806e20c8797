"""Projective TSDF integration into the block volume (`TSDFVolume`, Open3D's VoxelBlockGrid layout), in numba.

The same update as Open3D 0.20's `VoxelBlockGrid.integrate` (its CPU kernel: each voxel of the given blocks
projected to the nearest depth pixel, sdf = depth - z_cam, skipped below -trunc, clipped to +trunc, running
averages of the TSDF as a fraction of trunc and of the colour, weight + 1), in about a fifth of its CPU
time: Open3D's generic per-voxel kernel recomputes block and voxel coordinates through indexers, here one
block's transform is set up once and its 8x8x8 voxels are walked in storage order. The memory layout is
`TSDFVolume.blocks`'s: tsdf, weight (capacity, R, R, R) and color (capacity, R, R, R, 3) float32
[row, z, y, x], voxel (i, j, k) = block * R + (x, y, z) at world position (i, j, k) * voxel (metres).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import numba
import numpy as np

_THREADS = min(2, os.cpu_count() or 1)
"""Threads sharing an integration's blocks."""


@lru_cache(maxsize=1)
def _pool() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=_THREADS - 1, thread_name_prefix="integrate")


@numba.njit(cache=True, nogil=True, fastmath=True)
def _integrate(
    rows, keys, n0, nstep, tsdf, weight, color, depth, rgb, R, t, fx, fy, cx, cy, voxel, trunc, depth_max, fresh
):
    """Update blocks n0, n0 + nstep, ... of (rows (N,) int32 buffer rows, keys (N, 3) int32 block coordinates).

    depth (H, W) float32 metres, rgb (H, W, 3) uint8; R (3, 3), t (3,) cam_from_world; fresh (N,) bool: the
    block was just allocated (its memory is cleared first).

    Each row of R voxels along x is done in two passes: first the pixel each voxel projects to (no
    data-dependent branch, so the projections pipeline), then the update of the voxels that see a reading;
    with flat indices into the voxel arrays. About a fifth less CPU than one pass with [b, z, y, x] indexing,
    with the same values."""
    res = tsdf.shape[1]
    h, w = depth.shape
    umax, vmax = w - 1.0, h - 1.0
    inv_trunc = 1.0 / trunc
    sx, sy, sz = R[0, 0] * voxel, R[1, 0] * voxel, R[2, 0] * voxel
    dflat = depth.reshape(h * w)
    cflat = rgb.reshape(h * w, 3)
    tsdf1 = tsdf.reshape(-1)
    weight1 = weight.reshape(-1)
    color1 = color.reshape(-1, 3)
    pix = np.empty(res, np.int64)  # the pixel of each voxel of a row, -1 outside the image
    for n in range(n0, rows.shape[0], nstep):
        b = rows[n]
        if fresh[n]:
            tsdf[b] = 0.0
            weight[b] = 0.0
            color[b] = 0.0
        ox, oy, oz = keys[n, 0] * res * voxel, keys[n, 1] * res * voxel, keys[n, 2] * res * voxel
        for z in range(res):
            pz = oz + z * voxel
            for y in range(res):
                py = oy + y * voxel
                # camera coordinates of voxel x = 0 of this row (their step along x is sx, sy, sz)
                bx = R[0, 1] * py + R[0, 2] * pz + t[0] + R[0, 0] * ox
                by = R[1, 1] * py + R[1, 2] * pz + t[1] + R[1, 0] * ox
                bz = R[2, 1] * py + R[2, 2] * pz + t[2] + R[2, 0] * ox
                for x in range(res):
                    xc, yc, zc = bx + x * sx, by + x * sy, bz + x * sz
                    iz = 1.0 / zc if zc > 0.0 else 0.0  # behind the camera: rejected by ok
                    u = fx * xc * iz + cx
                    v = fy * yc * iz + cy
                    ok = (zc > 0.0) & (u >= 0.0) & (v >= 0.0) & (u <= umax) & (v <= vmax)
                    pix[x] = int(v) * w + int(u) if ok else -1
                base = ((b * res + z) * res + y) * res
                for x in range(res):
                    p = pix[x]
                    if p < 0:
                        continue
                    d = dflat[p]
                    sdf = d - (bz + x * sz)
                    if d <= 0.0 or d > depth_max or sdf < -trunc:
                        continue
                    f = (sdf if sdf < trunc else trunc) * inv_trunc
                    q = base + x
                    wo = weight1[q]
                    inv = 1.0 / (wo + 1.0)
                    tsdf1[q] = (wo * tsdf1[q] + f) * inv
                    for c in range(3):
                        color1[q, c] = (wo * color1[q, c] + cflat[p, c]) * inv
                    weight1[q] = wo + 1.0


def integrate_blocks(
    rows: np.ndarray,
    keys: np.ndarray,
    fresh: np.ndarray,
    tsdf: np.ndarray,
    weight: np.ndarray,
    color: np.ndarray,
    depth: np.ndarray,
    rgb: np.ndarray,
    K: np.ndarray,
    cam_from_world: np.ndarray,
    voxel: float,
    trunc: float,
    depth_max: float,
) -> None:
    """Fuse depth (H, W) float32 metres and rgb (H, W, 3) uint8 into the blocks at `rows` (N,) int32 with
    block coordinates `keys` (N, 3) int32, in place (`fresh` (N,) bool: clear the block first).

    K (3, 3): a voxel projecting to pixel coordinates (u, v) reads pixel (int(u), int(v)), as Open3D does
    (so pass cx, cy shifted by +0.5 for OpenCV's integer pixel centres); cam_from_world (4, 4)."""
    T = np.asarray(cam_from_world, np.float64)
    args = (
        np.ascontiguousarray(rows, np.int32),
        np.ascontiguousarray(keys, np.int32),
    )
    rest = (
        tsdf,
        weight,
        color,
        np.ascontiguousarray(depth, np.float32),
        np.ascontiguousarray(rgb, np.uint8),
        np.ascontiguousarray(T[:3, :3]),
        np.ascontiguousarray(T[:3, 3]),
        float(K[0, 0]),
        float(K[1, 1]),
        float(K[0, 2]),
        float(K[1, 2]),
        float(voxel),
        float(trunc),
        float(depth_max),
        np.ascontiguousarray(fresh, np.bool_),
    )
    n = _THREADS
    if n == 1 or len(args[0]) < 64:
        _integrate(args[0], args[1], 0, 1, *rest)
        return
    # the kernel releases the GIL: every other block on a second thread (disjoint blocks)
    futures = [_pool().submit(_integrate, args[0], args[1], i, n, *rest) for i in range(1, n)]
    _integrate(args[0], args[1], 0, n, *rest)
    for f in futures:
        f.result()
