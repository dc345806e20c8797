"""Marching cubes over the sparse block TSDF, compiled with numba, on 2 threads.

The surface Open3D 0.20's `VoxelBlockGrid.extract_triangle_mesh` gives: a cube joins 8 voxel corners
(x .. x + 1, ...) whose weights all exceed the threshold; a corner is inside where its TSDF < 0; a vertex
lies on each cube edge whose corners differ, at voxel * (i + ratio) with ratio = -tsdf_o / (tsdf_e -
tsdf_o) along the edge from its lower corner (float32, as Open3D computes it), coloured by the same
interpolation of the two voxels' colours; each edge's vertex is shared by the cubes around it. So the
vertices are Open3D's. The triangles join them by a table built here (`cube_table`) rather than Paul
Bourke's: on a face with 4 crossed edges (2 inside corners diagonally opposite) each inside corner is cut
off by its own segment, the same rule for the two cubes that share the face, so the mesh has no cracks. A
cube's triangles fan out over each closed loop of crossed edges, so a loop of k vertices gives k - 2
triangles as in any table; the counts differ from Open3D's only in cubes whose faces are ambiguous.
Triangles face the outside (TSDF > 0, the side the camera saw), as Open3D's do. Vertices are numbered by
block row, voxel, edge, so a mesh is the same from call to call (Open3D's order changes).

The volume is `TSDFVolume`'s: tsdf, weight (C, R, R, R) and color (C, R, R, R, 3) float32 [row, z, y, x],
keys (C, 3) int32 block coordinates of rows [0, n).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import numba
import numpy as np

_THREADS = min(2, os.cpu_count() or 1)


@lru_cache(maxsize=1)
def _pool() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=max(_THREADS - 1, 1), thread_name_prefix="marching")


def _corner(i: int) -> np.ndarray:
    return np.array([i & 1, (i >> 1) & 1, (i >> 2) & 1])


def _edges() -> list[tuple[int, int, int]]:
    """The cube's 12 edges as (lower corner, upper corner, axis); corner i sits at (i & 1, i >> 1 & 1, i >> 2 & 1)."""
    return [(c, c | (1 << a), a) for a in range(3) for c in range(8) if not c & (1 << a)]


@lru_cache(maxsize=1)
def cube_table() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tri (256, 15) int8 edge indices of each configuration's triangles, -1 after the last; count (256,)
    int8 triangles; edge (12, 4) int8: each edge's lower corner (x, y, z) and axis). Configuration bit i:
    corner i inside (TSDF < 0). Triangle corners run counter-clockwise seen from outside."""
    edges = _edges()
    index = {(a, b): e for e, (a, b, _) in enumerate(edges)}
    index.update({(b, a): e for (a, b), e in list(index.items())})
    faces = []  # each face's 4 corners in cyclic order
    for a in range(3):
        b, c = [k for k in range(3) if k != a]
        for side in (0, 1):
            base = side << a
            faces.append([base, base | 1 << b, base | 1 << b | 1 << c, base | 1 << c])
    mid = np.array([(_corner(a) + _corner(b)) / 2.0 for a, b, _ in edges])
    tri = np.full((256, 15), -1, np.int8)
    count = np.zeros(256, np.int8)
    for cfg in range(256):
        inside = [bool(cfg >> i & 1) for i in range(8)]
        links: dict[int, list[int]] = {}
        for q in faces:
            cut = [index[q[k], q[(k + 1) % 4]] for k in range(4) if inside[q[k]] != inside[q[(k + 1) % 4]]]
            if len(cut) == 2:
                pairs = [cut]
            elif len(cut) == 4:  # each inside corner cut off by its own segment
                pairs = [[index[q[k - 1], q[k]], index[q[k], q[(k + 1) % 4]]] for k in range(4) if inside[q[k]]]
            else:
                pairs = []
            for e0, e1 in pairs:
                links.setdefault(e0, []).append(e1)
                links.setdefault(e1, []).append(e0)
        done: set[int] = set()
        out: list[int] = []
        for start in sorted(links):
            if start in done:
                continue
            loop, prev, cur = [start], -1, start
            while True:
                done.add(cur)
                nxt = links[cur][0] if links[cur][0] != prev else links[cur][1]
                if nxt == start:
                    break
                loop.append(nxt)
                prev, cur = cur, nxt
            # outward: from the inside corner to the outside one of each crossed edge
            out_dir = sum((_corner(b) - _corner(a)) * (1 if inside[a] else -1) for a, b, _ in (edges[e] for e in loop))
            p = mid[loop]
            normal = np.cross(p, np.roll(p, -1, axis=0)).sum(0)  # Newell's normal of the loop
            if normal @ out_dir < 0:
                loop = loop[::-1]
            for k in range(1, len(loop) - 1):
                out += [loop[0], loop[k], loop[k + 1]]
        tri[cfg, : len(out)] = out
        count[cfg] = len(out) // 3
    edge = np.array([list(_corner(a)) + [axis] for a, _, axis in edges], np.int8)
    return tri, count, edge


@numba.njit(cache=True, nogil=True)
def _cubes(t0, tstep, n, tsdf, weight, nb, thr, count, tri, edge, cube, vid):
    """Each cube's configuration into cube (n, R, R, R) uint8 (0 where a corner is missing or too light), and
    -2 into vid (n, R, R, R, 3) int32 at the edges its triangles use (by the edge's lower voxel and axis).
    R is a power of two (block coordinates by shifts and masks)."""
    res = tsdf.shape[1]
    shift = 0
    while (1 << shift) < res:
        shift += 1
    low = res - 1
    for b in range(t0, n, tstep):
        for z in range(res):
            for y in range(res):
                for x in range(res):
                    if weight[b, z, y, x] <= thr:  # corner 0: most voxels stop here
                        continue
                    cfg = 1 if tsdf[b, z, y, x] < 0 else 0
                    ok = True
                    if x < low and y < low and z < low:  # all 8 corners in this block
                        for i in range(1, 8):
                            cx, cy, cz = x + (i & 1), y + ((i >> 1) & 1), z + ((i >> 2) & 1)
                            if weight[b, cz, cy, cx] <= thr:
                                ok = False
                                break
                            if tsdf[b, cz, cy, cx] < 0:
                                cfg |= 1 << i
                    else:
                        for i in range(1, 8):
                            cx, cy, cz = x + (i & 1), y + ((i >> 1) & 1), z + ((i >> 2) & 1)
                            r = nb[b, (cx >> shift) + 2 * (cy >> shift) + 4 * (cz >> shift)]
                            if r < 0:
                                ok = False
                                break
                            lx, ly, lz = cx & low, cy & low, cz & low
                            if weight[r, lz, ly, lx] <= thr:
                                ok = False
                                break
                            if tsdf[r, lz, ly, lx] < 0:
                                cfg |= 1 << i
                    if not ok:
                        continue
                    cube[b, z, y, x] = cfg
                    for k in range(3 * count[cfg]):
                        e = tri[cfg, k]
                        cx, cy, cz = x + edge[e, 0], y + edge[e, 1], z + edge[e, 2]
                        r = nb[b, (cx >> shift) + 2 * (cy >> shift) + 4 * (cz >> shift)]
                        vid[r, cz & low, cy & low, cx & low, edge[e, 3]] = -2


@numba.njit(cache=True, nogil=True)
def _count_vertices(t0, tstep, n, vid, out):
    res = vid.shape[1]
    for b in range(t0, n, tstep):
        c = 0
        for z in range(res):
            for y in range(res):
                for x in range(res):
                    for a in range(3):
                        if vid[b, z, y, x, a] == -2:
                            c += 1
        out[b] = c


@numba.njit(cache=True, nogil=True)
def _vertices(t0, tstep, n, tsdf, color, keys, nb, voxel, base, vid, verts, cols):
    """Number the marked edges from base[b] in block b and put their vertex (world, metres) and colour."""
    res = tsdf.shape[1]
    shift = 0
    while (1 << shift) < res:
        shift += 1
    low = res - 1
    for b in range(t0, n, tstep):
        k = base[b]
        for z in range(res):
            for y in range(res):
                for x in range(res):
                    for a in range(3):
                        if vid[b, z, y, x, a] != -2:
                            continue
                        vid[b, z, y, x, a] = k
                        ex, ey, ez = x + (a == 0), y + (a == 1), z + (a == 2)
                        r = nb[b, (ex >> shift) + 2 * (ey >> shift) + 4 * (ez >> shift)]
                        ex, ey, ez = ex & low, ey & low, ez & low
                        to = tsdf[b, z, y, x]
                        ratio = (np.float32(0.0) - to) / (tsdf[r, ez, ey, ex] - to)
                        gx = np.float32(keys[b, 0] * res + x) + (ratio if a == 0 else np.float32(0.0))
                        gy = np.float32(keys[b, 1] * res + y) + (ratio if a == 1 else np.float32(0.0))
                        gz = np.float32(keys[b, 2] * res + z) + (ratio if a == 2 else np.float32(0.0))
                        verts[k, 0], verts[k, 1], verts[k, 2] = voxel * gx, voxel * gy, voxel * gz
                        for c in range(3):
                            cols[k, c] = (
                                (np.float32(1.0) - ratio) * color[b, z, y, x, c] + ratio * color[r, ez, ey, ex, c]
                            ) / np.float32(255.0)
                        k += 1


@numba.njit(cache=True, nogil=True)
def _count_triangles(t0, tstep, n, cube, count, out):
    res = cube.shape[1]
    for b in range(t0, n, tstep):
        c = 0
        for z in range(res):
            for y in range(res):
                for x in range(res):
                    c += count[cube[b, z, y, x]]
        out[b] = c


@numba.njit(cache=True, nogil=True)
def _triangles(t0, tstep, n, cube, nb, count, tri, edge, vid, base, faces):
    res = cube.shape[1]
    shift = 0
    while (1 << shift) < res:
        shift += 1
    low = res - 1
    for b in range(t0, n, tstep):
        k = base[b]
        for z in range(res):
            for y in range(res):
                for x in range(res):
                    cfg = cube[b, z, y, x]
                    for j in range(3 * count[cfg]):
                        e = tri[cfg, j]
                        cx, cy, cz = x + edge[e, 0], y + edge[e, 1], z + edge[e, 2]
                        r = nb[b, (cx >> shift) + 2 * (cy >> shift) + 4 * (cz >> shift)]
                        faces[k + j // 3, j % 3] = vid[r, cz & low, cy & low, cx & low, edge[e, 3]]
                    k += count[cfg]


def _parallel(kernel, *args) -> None:
    """kernel(t0, tstep, *args) over every other block on a second thread (the kernels release the GIL)."""
    if _THREADS == 1:
        kernel(0, 1, *args)
        return
    futures = [_pool().submit(kernel, t, _THREADS, *args) for t in range(1, _THREADS)]
    kernel(0, _THREADS, *args)
    for f in futures:
        f.result()


def marching_cubes(
    tsdf: np.ndarray,
    weight: np.ndarray,
    color: np.ndarray,
    keys: np.ndarray,
    nb: np.ndarray,
    voxel: float,
    weight_threshold: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (V, 3) float32 metres (world), faces (F, 3) int32, colours (V, 3) float32 in [0, 1]) of the
    blocks keys (n, 3) int32 (rows [0, n) of the arrays) with neighbours nb (n, 8) int32 (`blocks.neighbours`)."""
    n = len(keys)
    res = tsdf.shape[1]
    tri, count, edge = cube_table()
    cube = np.zeros((n, res, res, res), np.uint8)
    vid = np.full((n, res, res, res, 3), -1, np.int32)
    thr = np.float32(weight_threshold)
    _parallel(_cubes, n, tsdf, weight, nb, thr, count, tri, edge, cube, vid)
    per_block = np.zeros(n, np.int64)
    _parallel(_count_vertices, n, vid, per_block)
    base = np.concatenate([[0], np.cumsum(per_block)])
    verts = np.empty((int(base[-1]), 3), np.float32)
    cols = np.empty((int(base[-1]), 3), np.float32)
    _parallel(_vertices, n, tsdf, color, keys, nb, np.float32(voxel), base, vid, verts, cols)
    _parallel(_count_triangles, n, cube, count, per_block)
    tbase = np.concatenate([[0], np.cumsum(per_block)])
    faces = np.empty((int(tbase[-1]), 3), np.int32)
    _parallel(_triangles, n, cube, nb, count, tri, edge, vid, tbase, faces)
    return verts, faces, cols
