"""Fast writing of a fused mesh: text OBJ (vertex colours as OBJ's `v x y z r g b` extension) and binary PLY.

trimesh's OBJ export formats each number in Python: about 2.6 s for the 426k faces of the TUM fr1_rpy
mesh, as long as a third of its tracking. Here the digits are written by a compiled loop into one byte
buffer: fixed point with 6 decimals (1 micrometre; the TSDF voxels are a centimetre), 1-based faces.
The PLY is the layout trimesh writes (float32 x y z, uchar RGBA per vertex, uchar-counted int faces), from
numpy records: `fuse` then never imports trimesh (about half a CPU second of its start-up).
"""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np

_DECIMALS = 6
_SCALE = 10**_DECIMALS


@numba.njit(cache=True, nogil=True)
def _put_int(buf, pos, n):
    """Decimal digits of n >= 0 at buf[pos:]; returns the new end."""
    if n == 0:
        buf[pos] = 48
        return pos + 1
    start = pos
    while n > 0:
        buf[pos] = 48 + n % 10
        n //= 10
        pos += 1
    # reverse the digits in place
    a, b = start, pos - 1
    while a < b:
        buf[a], buf[b] = buf[b], buf[a]
        a += 1
        b -= 1
    return pos


@numba.njit(cache=True, nogil=True)
def _put_fixed(buf, pos, x, scale, decimals):
    """x with `decimals` digits after the point at buf[pos:]; returns the new end."""
    q = np.int64(np.round(abs(x) * scale))
    if x < 0 and q != 0:
        buf[pos] = 45  # '-'
        pos += 1
    pos = _put_int(buf, pos, q // scale)
    buf[pos] = 46  # '.'
    pos += 1
    frac = q % scale
    for d in range(decimals - 1, -1, -1):
        buf[pos + d] = 48 + frac % 10
        frac //= 10
    return pos + decimals


@numba.njit(cache=True, nogil=True)
def _format(vertices, colors, faces, scale, decimals):
    # per number at most: sign, 19 integer digits, point, decimals, separator
    per = 22 + decimals
    buf = np.empty(vertices.shape[0] * (2 + 6 * per) + faces.shape[0] * (2 + 3 * 21), np.uint8)
    pos = 0
    for i in range(vertices.shape[0]):
        buf[pos], buf[pos + 1] = 118, 32  # 'v '
        pos += 2
        for k in range(3):
            pos = _put_fixed(buf, pos, vertices[i, k], scale, decimals)
            buf[pos] = 32
            pos += 1
        for k in range(3):
            pos = _put_fixed(buf, pos, colors[i, k], scale, decimals)
            buf[pos] = 32 if k < 2 else 10
            pos += 1
    for i in range(faces.shape[0]):
        buf[pos], buf[pos + 1] = 102, 32  # 'f '
        pos += 2
        for k in range(3):
            pos = _put_int(buf, pos, faces[i, k] + 1)
            buf[pos] = 32 if k < 2 else 10
            pos += 1
    return buf[:pos]


def obj_bytes(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray) -> bytes:
    """OBJ text of vertices (N, 3) metres, faces (M, 3) 0-based indices, colors (N, 3) in [0, 1]."""
    v = np.ascontiguousarray(vertices, np.float64)
    c = np.ascontiguousarray(colors, np.float64)
    f = np.ascontiguousarray(faces, np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or c.shape != v.shape or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"obj_bytes: vertices {v.shape}, colors {c.shape}, faces {f.shape}")
    if len(v) and not np.all(np.isfinite(v)):
        raise ValueError("obj_bytes: vertices must be finite")
    head = b"# occlusar fused mesh: v x y z r g b\n"
    return head + _format(v, c, f, _SCALE, _DECIMALS).tobytes()


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray) -> None:
    """Write `obj_bytes` to path (the caller makes it atomic)."""
    Path(path).write_bytes(obj_bytes(vertices, faces, colors))


def ply_bytes(vertices: np.ndarray, faces: np.ndarray, rgba: np.ndarray) -> bytes:
    """Binary little-endian PLY of vertices (N, 3) metres, faces (M, 3) 0-based indices, rgba (N, 4) uint8."""
    v = np.asarray(vertices)
    f = np.asarray(faces)
    c = np.asarray(rgba)
    if v.ndim != 2 or v.shape[1] != 3 or c.shape != (len(v), 4) or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"ply_bytes: vertices {v.shape}, rgba {c.shape}, faces {f.shape}")
    vert = np.empty(len(v), [("xyz", "<f4", 3), ("rgba", "u1", 4)])
    vert["xyz"], vert["rgba"] = v, c
    face = np.empty(len(f), [("n", "u1"), ("idx", "<i4", 3)])
    face["n"], face["idx"] = 3, f
    head = (
        "ply\nformat binary_little_endian 1.0\ncomment occlusar fused mesh\n"
        f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    return head.encode() + vert.tobytes() + face.tobytes()


def write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray, rgba: np.ndarray) -> None:
    """Write `ply_bytes` to path (the caller makes it atomic)."""
    Path(path).write_bytes(ply_bytes(vertices, faces, rgba))
