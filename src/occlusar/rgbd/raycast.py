"""Ray casting of a sparse block TSDF (KinectFusion's model prediction), compiled with numba.

The volume is `TSDFVolume`'s memory read in place (`TSDFVolume.blocks`, Open3D's VoxelBlockGrid layout): `keys` (N, 3) int32 block
coordinates, `tsdf` and `weight` (capacity, R, R, R) float32 indexed [block, z, y, x], the TSDF of voxel
(i, j, k) = block * R + (x, y, z) stored at the voxel CORNER (i, j, k) * voxel (world frame, metres), as a
fraction of the truncation distance in [-1, 1]. Open3D's own `VoxelBlockGrid.ray_cast` is not used: it can
spin forever on some calls (randomly, on the same input), and it samples the voxel at floor(x / voxel), which
puts the surface half a voxel off.

Each ray marches over the depth range where blocks lie in its 8x8 pixel tile (a range map: the corners of
the blocks projected into the image, as Open3D does), clipped to [`depth_min`, `depth_max`]: across a
missing block in one step to where the ray leaves it, through observed voxels by 0.8 of their TSDF distance
(at least half a voxel), through unobserved ones voxel by voxel. The first +/- sign change is the surface; its depth is interpolated linearly between the two
trilinear TSDF samples around it. A -/+ change (the back of a surface) ends the ray with no depth.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import numba
import numpy as np

_THREADS = min(2, os.cpu_count() or 1)
"""Threads sharing a raycast's rows."""


@lru_cache(maxsize=1)
def _pool() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=_THREADS - 1, thread_name_prefix="raycast")


def block_table(keys: np.ndarray, buf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Open-addressing hash table of blocks: (table_keys (S, 3) int32, table_buf (S,) int32, -1 = empty).

    keys: (N, 3) int32 block coordinates of the active blocks; buf: (N,) their rows in the attribute arrays.
    S is a power of two >= 2N, so probes stay short.
    """
    size = 1 << max(4, int(2 * max(len(keys), 1) - 1).bit_length())
    return _build(np.ascontiguousarray(keys, np.int32), np.ascontiguousarray(buf, np.int32), size)


@numba.njit(cache=True)
def _slot(x, y, z, mask):
    return ((np.int64(x) * 73856093) ^ (np.int64(y) * 19349669) ^ (np.int64(z) * 83492791)) & mask


@numba.njit(cache=True, nogil=True)
def _build(keys, buf, size):
    tk = np.zeros((size, 3), np.int32)
    tb = np.full(size, -1, np.int32)
    mask = size - 1
    for n in range(keys.shape[0]):
        s = _slot(keys[n, 0], keys[n, 1], keys[n, 2], mask)
        while tb[s] >= 0:
            s = (s + 1) & mask
        tk[s, 0], tk[s, 1], tk[s, 2] = keys[n, 0], keys[n, 1], keys[n, 2]
        tb[s] = buf[n]
    return tk, tb


@numba.njit(cache=True)
def _find(tk, tb, bx, by, bz):
    mask = tb.shape[0] - 1
    s = _slot(bx, by, bz, mask)
    while tb[s] >= 0:
        if tk[s, 0] == bx and tk[s, 1] == by and tk[s, 2] == bz:
            return tb[s]
        s = (s + 1) & mask
    return -1


_OFF = 1 << 22
"""Voxel-index offset so that int() truncation is floor() for any point within 40 km (at 1 cm) of the origin."""


@numba.njit(cache=True)
def _floor(x):
    return int(x + _OFF) - _OFF


@numba.njit(cache=True, nogil=True, fastmath=True)
def _trilinear(tk, tb, tsdf, weight, gx, gy, gz, shift, wmin):
    """TSDF at voxel-unit position (gx, gy, gz) from its 8 corner voxels; nan if any is missing or unobserved."""
    res = 1 << shift
    i0, j0, k0 = _floor(gx), _floor(gy), _floor(gz)
    fx, fy, fz = gx - i0, gy - j0, gz - k0
    b0 = _find(tk, tb, i0 >> shift, j0 >> shift, k0 >> shift)
    x0, y0, z0 = i0 & (res - 1), j0 & (res - 1), k0 & (res - 1)
    inside = b0 >= 0 and x0 < res - 1 and y0 < res - 1 and z0 < res - 1  # all 8 corners in one block
    acc = 0.0
    for dk in range(2):
        wz = fz if dk else 1.0 - fz
        for dj in range(2):
            wy = fy if dj else 1.0 - fy
            for di in range(2):
                wx = fx if di else 1.0 - fx
                if inside:
                    b, x, y, z = b0, x0 + di, y0 + dj, z0 + dk
                else:
                    i, j, k = i0 + di, j0 + dj, k0 + dk
                    b = _find(tk, tb, i >> shift, j >> shift, k >> shift)
                    if b < 0:
                        return np.nan
                    x, y, z = i & (res - 1), j & (res - 1), k & (res - 1)
                if weight[b, z, y, x] < wmin:
                    return np.nan
                acc += wx * wy * wz * tsdf[b, z, y, x]
    return acc


TILE = 8
"""Pixels per side of a range-map tile."""


@numba.njit(cache=True, nogil=True)
def _range_map(keys, res, voxel, Rcw, tcw, fx, fy, cx, cy, width, height, zmin):
    """Per 8x8 tile (ty, tx): near and far camera depth (m) of the blocks projecting into it (inf, -inf: none).

    Each block's box is grown by a voxel, so the nearest-voxel cells of its border lie inside.
    """
    th, tw = (height + TILE - 1) // TILE, (width + TILE - 1) // TILE
    near = np.full((th, tw), np.inf)
    far = np.full((th, tw), -np.inf)
    size = res * voxel
    for n in range(keys.shape[0]):
        umin, umax, vmin, vmax = np.inf, -np.inf, np.inf, -np.inf
        z0, z1 = np.inf, -np.inf
        behind = False
        for c in range(8):
            px = (keys[n, 0] * res - 1) * voxel + (size + 2 * voxel) * (c & 1)
            py = (keys[n, 1] * res - 1) * voxel + (size + 2 * voxel) * ((c >> 1) & 1)
            pz = (keys[n, 2] * res - 1) * voxel + (size + 2 * voxel) * ((c >> 2) & 1)
            x = Rcw[0, 0] * px + Rcw[0, 1] * py + Rcw[0, 2] * pz + tcw[0]
            y = Rcw[1, 0] * px + Rcw[1, 1] * py + Rcw[1, 2] * pz + tcw[1]
            z = Rcw[2, 0] * px + Rcw[2, 1] * py + Rcw[2, 2] * pz + tcw[2]
            z0, z1 = min(z0, z), max(z1, z)
            if z < zmin:
                behind = True
                continue
            u, v = fx * x / z + cx, fy * y / z + cy
            umin, umax, vmin, vmax = min(umin, u), max(umax, u), min(vmin, v), max(vmax, v)
        if z1 < zmin:
            continue
        if behind:  # the box reaches behind the nearest depth: its projection is unbounded
            a0, a1, b0, b1 = 0, tw - 1, 0, th - 1
        else:
            if umax < -0.5 or vmax < -0.5 or umin > width - 0.5 or vmin > height - 0.5:
                continue
            a0, a1 = max(int(np.floor(umin / TILE)), 0), min(int(np.floor(umax / TILE)), tw - 1)
            b0, b1 = max(int(np.floor(vmin / TILE)), 0), min(int(np.floor(vmax / TILE)), th - 1)
        for b in range(b0, b1 + 1):
            for a in range(a0, a1 + 1):
                near[b, a] = min(near[b, a], z0)
                far[b, a] = max(far[b, a], z1)
    return near, far


@numba.njit(cache=True, nogil=True, fastmath=True)
def _cast(
    out, v0, vstep, tk, tb, tsdf, weight, near, far, start, R, o, fx, fy, cx, cy, voxel, trunc, zmin, zmax, wmin, span
):
    """Fill rows v0, v0 + vstep, ... of out (H, W) float32; start (H, W) float32: per-pixel start depths
    (0 = the tile's near; a ray whose first observed sample from its start lies behind a surface restarts
    at the tile's near); a ray from its own start ends `span` beyond it (unless it restarts)."""
    res = tsdf.shape[1]
    width = out.shape[1]
    shift = 0
    while (1 << shift) < res:
        shift += 1
    inv_v = 1.0 / voxel
    for v in range(v0, out.shape[0], vstep):
        for u in range(width):
            # ray o + z * d (world frame) with d the direction of unit camera depth, so z is the depth
            ux, uy = (u - cx) / fx, (v - cy) / fy
            dx = R[0, 0] * ux + R[0, 1] * uy + R[0, 2]
            dy = R[1, 0] * ux + R[1, 1] * uy + R[1, 2]
            dz = R[2, 0] * ux + R[2, 1] * uy + R[2, 2]
            step_min = 0.5 * voxel / np.sqrt(dx * dx + dy * dy + dz * dz)  # half a voxel of ray, in depth
            z_near, z_end = max(zmin, near[v // TILE, u // TILE]), min(zmax, far[v // TILE, u // TILE])
            z = max(z_near, start[v, u])
            guided = z > z_near  # may have skipped a surface in front: checked at the first observed sample
            z_stop = min(z_end, z + span) if guided else z_end
            have_prev, prev_f, prev_z = False, 0.0, 0.0
            cbx, cby, cbz, b = 1 << 30, 0, 0, -1  # the block of the last sample, looked up once
            while z < z_stop:
                gx, gy, gz = (o[0] + z * dx) * inv_v, (o[1] + z * dy) * inv_v, (o[2] + z * dz) * inv_v
                i, j, k = _floor(gx + 0.5), _floor(gy + 0.5), _floor(gz + 0.5)
                bx, by, bz = i >> shift, j >> shift, k >> shift
                if bx != cbx or by != cby or bz != cbz:
                    cbx, cby, cbz = bx, by, bz
                    b = _find(tk, tb, bx, by, bz)
                if b < 0:
                    # jump to where the ray leaves this block's nearest-voxel cells
                    z_exit = z_stop
                    for a in range(3):
                        da = dx if a == 0 else (dy if a == 1 else dz)
                        if da == 0.0:
                            continue
                        ba = bx if a == 0 else (by if a == 1 else bz)
                        edge = (ba * res + (res - 0.5 if da > 0 else -0.5)) * voxel
                        t = (edge - o[a]) / da
                        if t < z_exit:
                            z_exit = t
                    z = max(z_exit, z) + 1e-3 * step_min
                    have_prev = False
                    continue
                x, y, zz = i & (res - 1), j & (res - 1), k & (res - 1)
                if weight[b, zz, y, x] < wmin:
                    have_prev = False
                    z += 2.0 * step_min
                    continue
                f = tsdf[b, zz, y, x]
                if guided:
                    guided = False
                    if f <= 0.0:  # started behind a surface: march the whole range
                        z, z_stop = z_near, z_end
                        continue
                if have_prev:
                    if prev_f > 0.0 and f <= 0.0:
                        fa = _trilinear(
                            tk,
                            tb,
                            tsdf,
                            weight,
                            (o[0] + prev_z * dx) * inv_v,
                            (o[1] + prev_z * dy) * inv_v,
                            (o[2] + prev_z * dz) * inv_v,
                            shift,
                            wmin,
                        )
                        fb = _trilinear(tk, tb, tsdf, weight, gx, gy, gz, shift, wmin)
                        if not (fa > 0.0 and fb <= 0.0):  # also when a corner is missing (nan)
                            fa, fb = prev_f, f
                        out[v, u] = prev_z + (z - prev_z) * fa / (fa - fb)
                        break
                    if prev_f < 0.0 and f > 0.0:
                        break  # left a surface through its back: nothing visible on this ray
                have_prev, prev_f, prev_z = True, f, z
                # the surface is at least f * trunc away along the ray: step most of that, at least half a voxel
                z += max(1.6 * f * trunc / voxel, 1.0) * step_min if f > 0.0 else step_min


def raycast(
    keys: np.ndarray,
    table: tuple[np.ndarray, np.ndarray],
    tsdf: np.ndarray,
    weight: np.ndarray,
    voxel: float,
    trunc: float,
    K: np.ndarray,
    cam_from_world: np.ndarray,
    width: int,
    height: int,
    depth_min: float,
    depth_max: float,
    weight_threshold: float,
    range_keys: np.ndarray | None = None,
    start: np.ndarray | None = None,
    span: float = np.inf,
) -> np.ndarray:
    """Depth (height, width) float32 metres (z in the camera, OpenCV axes) of the first surface; 0 = none.

    keys: (N, 3) int32 active block coordinates; table: their `block_table`; range_keys: the blocks whose
    projection bounds each ray's depth range (default: all; fewer, e.g. those the last frame saw, make
    rays shorter); tsdf, weight: (capacity, R, R, R) float32 [block, z, y, x];
    voxel: voxel size (m); trunc: truncation distance (m); K (3, 3) with pixel centres at integers;
    cam_from_world (4, 4). Voxels seen with weight < weight_threshold count as unobserved. start: (height,
    width) depths (m) where each ray may begin, 0 = its tile's near (e.g. a little in front of the depth a
    frame fused from this very pose saw: rays then skip the free space in front of the surface; a ray whose
    first observed sample lies behind a surface marches its whole range). span: a ray begun at its start
    ends this far (m) beyond it without a surface (most such rays pass through holes of the model: they
    would march on to their tile's far end); one that restarts marches its whole range.
    """
    cam_from_world = np.asarray(cam_from_world, np.float64)
    world_from_cam = np.linalg.inv(cam_from_world)
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    rk = keys if range_keys is None else range_keys
    near, far = _range_map(
        np.ascontiguousarray(rk, np.int32),
        tsdf.shape[1],
        float(voxel),
        np.ascontiguousarray(cam_from_world[:3, :3]),
        np.ascontiguousarray(cam_from_world[:3, 3]),
        fx,
        fy,
        cx,
        cy,
        int(width),
        int(height),
        float(depth_min),
    )
    out = np.zeros((int(height), int(width)), np.float32)
    if start is None:
        start = np.zeros_like(out)
    elif start.shape != out.shape:
        raise ValueError(f"raycast: start {start.shape} is not the output's {out.shape}")
    args = (
        table[0],
        table[1],
        tsdf,
        weight,
        near,
        far,
        np.ascontiguousarray(start, np.float32),
        np.ascontiguousarray(world_from_cam[:3, :3]),
        np.ascontiguousarray(world_from_cam[:3, 3]),
        fx,
        fy,
        cx,
        cy,
        float(voxel),
        float(trunc),
        float(depth_min),
        float(depth_max),
        float(weight_threshold),
        float(span),
    )
    # the kernel releases the GIL: every other row on a second thread (disjoint rows of one array)
    n = _THREADS
    if n == 1:
        _cast(out, 0, 1, *args)
        return out
    futures = [_pool().submit(_cast, out, i, n, *args) for i in range(1, n)]
    _cast(out, 0, n, *args)
    for f in futures:
        f.result()
    return out
