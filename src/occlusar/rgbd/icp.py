"""Point-to-plane ICP with projective data association, coarse to fine (KinectFusion, Newcombe et al. 2011).

Maps are per-pixel arrays in a camera frame (OpenCV axes): vertex map V (H, W, 3) float32 with
V(p) = D(p) K^-1 [u, v, 1] (zeros where there is no depth) and normal map N (H, W, 3) from the cross
product of neighbouring vertices (zeros where undefined). The source is the new frame; the target is
the model predicted at a reference camera (raycast of the fused volume). ICP estimates
`ref_from_cam` (4, 4); each Gauss-Newton step is accumulated in one compiled pass over the pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np


def vertex_map(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) depth in metres -> (H, W, 3) float32 camera-frame points, zero where depth is 0."""
    h, w = depth.shape
    u = (np.arange(w, dtype=np.float32) - np.float32(K[0, 2])) / np.float32(K[0, 0])
    v = (np.arange(h, dtype=np.float32) - np.float32(K[1, 2])) / np.float32(K[1, 1])
    d = depth.astype(np.float32, copy=False)
    out = np.empty((h, w, 3), np.float32)
    out[..., 0] = d * u[None, :]
    out[..., 1] = d * v[:, None]
    out[..., 2] = d
    return out


def normal_map(vertices: np.ndarray, max_jump: float = 0.05) -> np.ndarray:
    """(H, W, 3) vertices -> (H, W, 3) unit normals facing the camera, zero where a neighbour is missing.

    n(u, v) = (V(u+1, v) - V(u-1, v)) x (V(u, v+1) - V(u, v-1)); pixels whose neighbours differ in depth by
    more than `max_jump` times their depth (a silhouette) get no normal.
    """
    return _normals(np.ascontiguousarray(vertices, np.float32), np.float32(max_jump))


@numba.njit(cache=True, fastmath=True)
def _normals(V, max_jump):
    h, w = V.shape[0], V.shape[1]
    n = np.zeros_like(V)
    for y in range(1, h - 1):
        for x in range(1, w - 1):
            z = V[y, x, 2]
            if z <= 0:
                continue
            zl, zr, zu, zd = V[y, x - 1, 2], V[y, x + 1, 2], V[y - 1, x, 2], V[y + 1, x, 2]
            lim = max_jump * z
            if (zl <= 0 or zr <= 0 or zu <= 0 or zd <= 0 or abs(zl - z) > lim or abs(zr - z) > lim
                    or abs(zu - z) > lim or abs(zd - z) > lim):
                continue
            ax, ay, az = V[y, x + 1, 0] - V[y, x - 1, 0], V[y, x + 1, 1] - V[y, x - 1, 1], zr - zl
            bx, by, bz = V[y + 1, x, 0] - V[y - 1, x, 0], V[y + 1, x, 1] - V[y - 1, x, 1], zd - zu
            cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
            norm = np.sqrt(cx * cx + cy * cy + cz * cz)
            if norm == 0:
                continue
            # face the camera: the normal points against the viewing ray (towards the origin)
            if cx * V[y, x, 0] + cy * V[y, x, 1] + cz * z > 0:
                norm = -norm
            n[y, x, 0], n[y, x, 1], n[y, x, 2] = cx / norm, cy / norm, cz / norm
    return n


def downsample_depth(depth: np.ndarray, max_jump: float = 0.03) -> np.ndarray:
    """Half-size depth: mean of each 2x2 block's readings within `max_jump` m of its top-left reading."""
    h, w = depth.shape[0] // 2 * 2, depth.shape[1] // 2 * 2
    d = depth[:h, :w]
    blocks = np.stack([d[0::2, 0::2], d[1::2, 0::2], d[0::2, 1::2], d[1::2, 1::2]])
    ref = blocks[0]
    ok = (blocks > 0) & (np.abs(blocks - ref) < max_jump) & (ref > 0)
    cnt = ok.sum(0)
    s = np.where(ok, blocks, 0).sum(0)
    return np.where(cnt > 0, s / np.maximum(cnt, 1), 0).astype(np.float32)


def pyramid(depth: np.ndarray, K: np.ndarray, levels: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """[(vertices, normals, K_level)] from fine (level 0) to coarse."""
    out, d, Kl = [], depth, K.astype(np.float64)
    for lvl in range(levels):
        if lvl:
            d = downsample_depth(d)
            Kl = Kl.copy()
            Kl[:2, :2] *= 0.5
            Kl[:2, 2] = (Kl[:2, 2] + 0.5) * 0.5 - 0.5
        V = vertex_map(d, Kl)
        out.append((V, normal_map(V), Kl))
    return out


@numba.njit(cache=True, fastmath=True)
def _accumulate(Vs, Ns, T, Vt, Nt, fx, fy, cx, cy, dist_thr, cos_thr, huber):
    """One Gauss-Newton system A (6, 6), b (6,) for the twist (w, t); also inlier count and squared error."""
    A = np.zeros((6, 6))
    b = np.zeros(6)
    n_in = 0
    err2 = 0.0
    ht, wt = Vt.shape[0], Vt.shape[1]
    J = np.zeros(6)
    for y in range(Vs.shape[0]):
        for x in range(Vs.shape[1]):
            sz = Vs[y, x, 2]
            if sz <= 0 or Ns[y, x, 2] == 0 and Ns[y, x, 0] == 0 and Ns[y, x, 1] == 0:
                continue
            px = T[0, 0] * Vs[y, x, 0] + T[0, 1] * Vs[y, x, 1] + T[0, 2] * sz + T[0, 3]
            py = T[1, 0] * Vs[y, x, 0] + T[1, 1] * Vs[y, x, 1] + T[1, 2] * sz + T[1, 3]
            pz = T[2, 0] * Vs[y, x, 0] + T[2, 1] * Vs[y, x, 1] + T[2, 2] * sz + T[2, 3]
            if pz <= 0:
                continue
            u = int(fx * px / pz + cx + 0.5)
            v = int(fy * py / pz + cy + 0.5)
            if u < 0 or v < 0 or u >= wt or v >= ht:
                continue
            qz = Vt[v, u, 2]
            nx, ny, nz = Nt[v, u, 0], Nt[v, u, 1], Nt[v, u, 2]
            if qz <= 0 or (nx == 0 and ny == 0 and nz == 0):
                continue
            dx, dy, dz = px - Vt[v, u, 0], py - Vt[v, u, 1], pz - qz
            if dx * dx + dy * dy + dz * dz > dist_thr * dist_thr:
                continue
            sx = T[0, 0] * Ns[y, x, 0] + T[0, 1] * Ns[y, x, 1] + T[0, 2] * Ns[y, x, 2]
            sy = T[1, 0] * Ns[y, x, 0] + T[1, 1] * Ns[y, x, 1] + T[1, 2] * Ns[y, x, 2]
            sn = T[2, 0] * Ns[y, x, 0] + T[2, 1] * Ns[y, x, 1] + T[2, 2] * Ns[y, x, 2]
            if sx * nx + sy * ny + sn * nz < cos_thr:
                continue
            r = nx * dx + ny * dy + nz * dz
            wgt = 1.0 if abs(r) <= huber else huber / abs(r)
            # d r / d w = p x n, d r / d t = n   (left-multiplied increment exp([w, t]) T)
            J[0] = py * nz - pz * ny
            J[1] = pz * nx - px * nz
            J[2] = px * ny - py * nx
            J[3], J[4], J[5] = nx, ny, nz
            for i in range(6):
                b[i] += wgt * J[i] * r
                for j in range(i, 6):
                    A[i, j] += wgt * J[i] * J[j]
            n_in += 1
            err2 += r * r
    for i in range(6):
        for j in range(i):
            A[i, j] = A[j, i]
    return A, b, n_in, err2


def twist_to_se3(xi: np.ndarray) -> np.ndarray:
    """Exponential map of a twist (wx, wy, wz, tx, ty, tz) -> (4, 4)."""
    w, t = xi[:3], xi[3:]
    th = np.linalg.norm(w)
    Wx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-12:
        R, Vm = np.eye(3) + Wx, np.eye(3)
    else:
        a, bb = np.sin(th) / th, (1 - np.cos(th)) / th**2
        R = np.eye(3) + a * Wx + bb * Wx @ Wx
        Vm = np.eye(3) + bb * Wx + (th - np.sin(th)) / th**3 * Wx @ Wx
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, Vm @ t
    return T


@dataclass(frozen=True)
class ICPConfig:
    """Point-to-plane ICP settings."""

    iterations: tuple[int, ...] = (3, 5, 8)
    """Gauss-Newton iterations per pyramid level, fine to coarse (the length is the number of levels).
    Iterating at the finest level matters on clean-geometry scenes (synthetic ATE 2.9 mm with (0, 5, 8),
    2.0 mm with (4, 5, 8)); on tum_fr1_rpy it made no difference (1.33-1.37 cm)."""
    dist_threshold: float = 0.10
    """Correspondences further apart than this (metres) are rejected at the finest level (x2 per coarser level)."""
    angle_threshold_deg: float = 30.0
    """Correspondences whose normals differ by more than this are rejected."""
    huber: float = 0.02
    """Huber threshold of the point-to-plane residual (metres)."""
    stop_rotation_deg: float = 0.01
    """A level stops when the update rotates less than this ..."""
    stop_translation: float = 1e-4
    """... and translates less than this (metres)."""
    min_inlier_fraction: float = 0.15
    """Tracking fails when fewer of the frame's valid pixels find a correspondence at the finest level."""
    max_rms: float = 0.04
    """Tracking fails when the finest level's RMS point-to-plane residual exceeds this (metres). Real Kinect
    frames with motion blur reach 2-2.5 cm (tum_fr1_rpy) while tracked well; a lost frame is far above."""


@dataclass(frozen=True)
class ICPResult:
    """Estimated ref_from_cam (4, 4) and quality of the finest level."""

    ref_from_cam: np.ndarray
    inlier_fraction: float
    rms: float
    iterations: int
    ok: bool
    reason: str = ""


def icp(source_pyramid: list, target_vertices: np.ndarray, target_normals: np.ndarray, K_target: np.ndarray,
        init_ref_from_cam: np.ndarray, cfg: ICPConfig = ICPConfig()) -> ICPResult:
    """Align the source pyramid (from `pyramid`) to the target maps seen by a camera with K_target.

    `init_ref_from_cam` (4, 4) is the initial guess (e.g. the previous frame's pose). Correspondences are
    found by projecting each transformed source vertex into the target map (projective association).
    """
    T = np.asarray(init_ref_from_cam, np.float64).copy()
    fx, fy, cx, cy = K_target[0, 0], K_target[1, 1], K_target[0, 2], K_target[1, 2]
    cos_thr = float(np.cos(np.radians(cfg.angle_threshold_deg)))
    total_iters, n_in, err2 = 0, 0, 0.0
    levels = min(len(cfg.iterations), len(source_pyramid))
    for lvl in reversed(range(levels)):
        Vs, Ns, _ = source_pyramid[lvl]
        dist = cfg.dist_threshold * 2.0**lvl  # coarse levels reach further, fine levels reject more
        for _ in range(cfg.iterations[lvl]):
            A, b, n_in, err2 = _accumulate(Vs, Ns, T, target_vertices, target_normals, fx, fy, cx, cy,
                                           dist, cos_thr, cfg.huber * 2.0**lvl)
            total_iters += 1
            if n_in < 6:
                break
            try:
                xi = np.linalg.solve(A + 1e-9 * np.eye(6), -b)
            except np.linalg.LinAlgError:
                break
            T = twist_to_se3(xi) @ T
            if np.degrees(np.linalg.norm(xi[:3])) < cfg.stop_rotation_deg and np.linalg.norm(xi[3:]) < cfg.stop_translation:
                break
    # quality at the finest level, at the final pose
    Vs, Ns, _ = source_pyramid[0]
    _, _, n_in, err2 = _accumulate(Vs, Ns, T, target_vertices, target_normals, fx, fy, cx, cy,
                                   cfg.dist_threshold, cos_thr, cfg.huber)
    n_valid = int(np.count_nonzero(np.any(Ns != 0, axis=-1)))
    frac = n_in / max(n_valid, 1)
    rms = float(np.sqrt(err2 / max(n_in, 1)))
    reason = ""
    if frac < cfg.min_inlier_fraction:
        reason = f"only {frac:.0%} of pixels matched the model"
    elif rms > cfg.max_rms:
        reason = f"residual {rms * 100:.1f} cm"
    return ICPResult(T, frac, rms, total_iters, not reason, reason)
