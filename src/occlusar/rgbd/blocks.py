"""Block allocation of the sparse TSDF volume, compiled with numba: which 8x8x8-voxel blocks a depth frame
touches, found in (and added to) an open-addressing hash of block coordinates.

The touched blocks are Open3D 0.20's (`VoxelBlockGrid.compute_unique_block_coordinates`, its CPU kernel
DepthTouch): every 4th pixel of every 4th row with a reading d in (0, depth_max) puts 4 points on its ray, evenly from
max(d - trunc, 0) to min(d + trunc, depth_max), each into the block floor(p / block size), in float32 as
Open3D computes them, so the blocks are the same. Here the blocks are listed in pixel order (Open3D's come
in its hash set's order) and each block's row is the order it was first touched in, so a run is the same
from call to call.

The table is the one `raycast` reads (`raycast._find`): table_keys (S, 3) int32, table_rows (S,) int32 with
-1 for an empty slot, S a power of two kept at least twice the block count.
"""

from __future__ import annotations

import numba
import numpy as np

from .raycast import _slot

STRIDE = 4
"""Pixels between the readings that allocate blocks, along rows and columns (Open3D's)."""


@numba.njit(cache=True, nogil=True)
def _touch(depth, fx, fy, cx, cy, Rwc, twc, block_size, trunc, depth_max, tk, tb, keys, n, stamp, frame, out):
    """Add the blocks depth (H, W) float32 metres touches to the table; returns (n, m, done).

    fx .. depth_max float32; Rwc (3, 3), twc (3,) float32 world_from_cam. keys (C, 3) int32: block
    coordinates by row, rows [0, n) in use; stamp (C,) int32: the last frame that listed the row; out (>= C,)
    int32: the rows touched this frame, m of them, each once. New blocks take rows n, n + 1, ... until the
    rows run out or the table is half full; then done is False and the caller grows them and calls again
    (the blocks added so far stay, and are listed again)."""
    h, w = depth.shape
    cap = keys.shape[0]
    limit = tb.shape[0] // 2
    mask = tb.shape[0] - 1
    m = 0
    zero = np.float32(0.0)
    third = np.float32(3.0)
    ox, oy, oz = twc[0], twc[1], twc[2]
    for v in range(0, (h // STRIDE) * STRIDE, STRIDE):
        for u in range(0, (w // STRIDE) * STRIDE, STRIDE):
            d = depth[v, u]
            if not (d > zero and d < depth_max):
                continue
            # Open3D's Unproject at depth 1 and RigidTransform, in its order of float32 operations
            xc = (np.float32(u) - cx) / fx
            yc = (np.float32(v) - cy) / fy
            zc = np.float32(1.0)
            xg = Rwc[0, 0] * xc + Rwc[0, 1] * yc + Rwc[0, 2] * zc + ox
            yg = Rwc[1, 0] * xc + Rwc[1, 1] * yc + Rwc[1, 2] * zc + oy
            zg = Rwc[2, 0] * xc + Rwc[2, 1] * yc + Rwc[2, 2] * zc + oz
            dx, dy, dz = xg - ox, yg - oy, zg - oz
            t_min = max(d - trunc, zero)
            t_max = min(d + trunc, depth_max)
            t_step = (t_max - t_min) / third
            t = t_min
            for _ in range(4):
                bx = np.int32(np.floor((ox + t * dx) / block_size))
                by = np.int32(np.floor((oy + t * dy) / block_size))
                bz = np.int32(np.floor((oz + t * dz) / block_size))
                t += t_step
                s = _slot(bx, by, bz, mask)
                while tb[s] >= 0 and not (tk[s, 0] == bx and tk[s, 1] == by and tk[s, 2] == bz):
                    s = (s + 1) & mask
                row = tb[s]
                if row < 0:
                    if n >= cap or n >= limit:
                        return n, m, False
                    row = n
                    n += 1
                    tk[s, 0], tk[s, 1], tk[s, 2] = bx, by, bz
                    tb[s] = row
                    keys[row, 0], keys[row, 1], keys[row, 2] = bx, by, bz
                if stamp[row] != frame:
                    stamp[row] = frame
                    out[m] = row
                    m += 1
    return n, m, True


@numba.njit(cache=True, nogil=True)
def _rehash(keys, n, size):
    """A table of `size` slots (a power of two) holding rows [0, n) of keys (C, 3) int32."""
    tk = np.zeros((size, 3), np.int32)
    tb = np.full(size, -1, np.int32)
    mask = size - 1
    for row in range(n):
        s = _slot(keys[row, 0], keys[row, 1], keys[row, 2], mask)
        while tb[s] >= 0:
            s = (s + 1) & mask
        tk[s, 0], tk[s, 1], tk[s, 2] = keys[row, 0], keys[row, 1], keys[row, 2]
        tb[s] = row
    return tk, tb


@numba.njit(cache=True, nogil=True)
def neighbours(tk, tb, keys, n):
    """(n, 8) int32: the rows of the blocks at key + (dx, dy, dz), dx, dy, dz in {0, 1}, index dx + 2 dy + 4 dz
    (-1 where there is none), for rows [0, n) of keys."""
    out = np.full((n, 8), -1, np.int32)
    mask = tb.shape[0] - 1
    for row in range(n):
        for c in range(8):
            bx, by, bz = keys[row, 0] + (c & 1), keys[row, 1] + ((c >> 1) & 1), keys[row, 2] + ((c >> 2) & 1)
            s = _slot(bx, by, bz, mask)
            while tb[s] >= 0:
                if tk[s, 0] == bx and tk[s, 1] == by and tk[s, 2] == bz:
                    out[row, c] = tb[s]
                    break
                s = (s + 1) & mask
    return out


class BlockTable:
    """The blocks' coordinates by row and the hash from coordinates to rows; rows are never freed.

    `on_grow(capacity)` is called when the rows run out, to grow the arrays indexed by row to that many."""

    def __init__(self, capacity: int, on_grow):
        self.capacity, self.n, self.frame = int(capacity), 0, 0
        self.keys = np.zeros((self.capacity, 3), np.int32)
        self._stamp = np.full(self.capacity, -1, np.int32)
        self._out = np.zeros(self.capacity, np.int32)
        self._on_grow = on_grow
        self.table_keys, self.table_rows = _rehash(self.keys, 0, 1 << max(4, (2 * self.capacity - 1).bit_length()))

    def touch(
        self,
        depth: np.ndarray,
        K: np.ndarray,
        world_from_cam: np.ndarray,
        trunc: float,
        depth_max: float,
        block_size: float,
    ) -> np.ndarray:
        """(M,) int32 rows of the blocks depth (H, W) float32 metres touches seen with K (3, 3) from
        world_from_cam (4, 4), added where new (their voxels are whatever the row arrays hold: zeros)."""
        f32 = np.float32
        T = np.asarray(world_from_cam, np.float64).astype(np.float32)
        args = (
            np.ascontiguousarray(depth, np.float32),
            f32(K[0, 0]),
            f32(K[1, 1]),
            f32(K[0, 2]),
            f32(K[1, 2]),
            np.ascontiguousarray(T[:3, :3]),
            np.ascontiguousarray(T[:3, 3]),
            f32(block_size),
            f32(trunc),
            f32(depth_max),
        )
        self.frame += 1
        while True:
            n, m, done = _touch(
                *args, self.table_keys, self.table_rows, self.keys, self.n, self._stamp, self.frame, self._out
            )
            self.n = n
            if done:
                return self._out[:m].copy()
            if n >= self.capacity:
                self._grow(2 * self.capacity)
            if 2 * n >= len(self.table_rows):
                self.table_keys, self.table_rows = _rehash(self.keys, n, 2 * len(self.table_rows))
            self.frame += 1  # list the rows found so far again

    def _grow(self, capacity: int) -> None:
        keys = np.zeros((capacity, 3), np.int32)
        keys[: self.n] = self.keys[: self.n]
        stamp = np.full(capacity, -1, np.int32)
        stamp[: self.n] = self._stamp[: self.n]
        self.keys, self._stamp, self._out, self.capacity = keys, stamp, np.zeros(capacity, np.int32), capacity
        self._on_grow(capacity)
