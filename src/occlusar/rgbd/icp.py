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

from ..camera import OPENCV, Camera
from .config import ICPConfig


def vertex_map(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) depth in metres -> (H, W, 3) float32 camera-frame points, zero where depth is 0."""
    return _vertices(
        np.ascontiguousarray(depth, np.float32), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    )


@numba.njit(cache=True, fastmath=True, nogil=True)
def _vertices(d, fx, fy, cx, cy):
    h, w = d.shape
    out = np.empty((h, w, 3), np.float32)
    ifx, ify = np.float32(1.0 / fx), np.float32(1.0 / fy)
    fcx, fcy = np.float32(cx), np.float32(cy)
    for y in range(h):
        vy = (np.float32(y) - fcy) * ify
        for x in range(w):
            z = d[y, x]
            out[y, x, 0] = z * ((np.float32(x) - fcx) * ifx)
            out[y, x, 1] = z * vy
            out[y, x, 2] = z
    return out


def normal_map(vertices: np.ndarray, max_jump: float = 0.05, step: int = 1) -> np.ndarray:
    """(H, W, 3) vertices -> (H, W, 3) unit normals facing the camera, zero where a neighbour is missing.

    n(u, v) = (V(u+1, v) - V(u-1, v)) x (V(u, v+1) - V(u, v-1)); pixels whose neighbours differ in depth by
    more than `max_jump` times their depth (a silhouette) get no normal. With `step` > 1 only every step-th
    pixel of every step-th row gets a normal (the grid ICP's `fine_step` reads).
    """
    return _normals(np.ascontiguousarray(vertices, np.float32), np.float32(max_jump), step)


@numba.njit(cache=True, fastmath=True, nogil=True)
def _neighbours_smooth(z, zl, zr, zu, zd, lim):
    """Whether a pixel's four neighbours (depths zl, zr, zu, zd) are all valid and within `lim` of its depth z:
    only then is the central difference a surface's tangent and not a jump between surfaces."""
    return not (
        zl <= 0
        or zr <= 0
        or zu <= 0
        or zd <= 0
        or abs(zl - z) > lim
        or abs(zr - z) > lim
        or abs(zu - z) > lim
        or abs(zd - z) > lim
    )


@numba.njit(cache=True, fastmath=True, nogil=True)
def _normals(V, max_jump, step):
    h, w = V.shape[0], V.shape[1]
    n = np.zeros_like(V)
    for y in range(step, h - 1, step):
        for x in range(step, w - 1, step):
            z = V[y, x, 2]
            if z <= 0:
                continue
            zl, zr, zu, zd = V[y, x - 1, 2], V[y, x + 1, 2], V[y - 1, x, 2], V[y + 1, x, 2]
            if not _neighbours_smooth(z, zl, zr, zu, zd, max_jump * z):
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
    return _downsample(np.ascontiguousarray(depth, np.float32), np.float32(max_jump))


@numba.njit(cache=True, fastmath=True, nogil=True)
def _downsample(d, max_jump):
    h, w = d.shape[0] // 2, d.shape[1] // 2
    out = np.zeros((h, w), np.float32)
    for y in range(h):
        for x in range(w):
            ref = d[2 * y, 2 * x]
            if ref <= 0:
                continue
            s = np.float32(0.0)
            n = 0
            for dy in range(2):
                for dx in range(2):
                    z = d[2 * y + dy, 2 * x + dx]
                    if z > 0 and abs(z - ref) < max_jump:
                        s += z
                        n += 1
            out[y, x] = s / n
    return out


def pyramid(
    depth: np.ndarray, K: np.ndarray, levels: int, fine_step: int = 1, coarse_step: int = 1, coarsest_step: int = 1
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, int]]:
    """[(vertices, normals, K_level, stride)] from fine (level 0) to coarse.

    With fine_step > 1 level 0 holds only every fine_step-th pixel of every fine_step-th row (stride =
    fine_step: the pixels ICP reads there), its normals still from the full-resolution neighbours; with
    coarse_step > 1 level 1 likewise (`ICPConfig.coarse_step`), and the coarser levels with coarsest_step > 1
    (`ICPConfig.coarsest_step`)."""
    out, d, Kl = [], depth, K.astype(np.float64)
    for lvl in range(levels):
        if lvl:
            d = downsample_depth(d)
            Kl = Camera.from_K(Kl, convention=OPENCV).scaled_by(0.5).K_opencv
        step = fine_step if lvl == 0 else (coarse_step if lvl == 1 else coarsest_step)
        if step > 1:
            d32 = np.ascontiguousarray(d, np.float32)
            V, N = _grid_maps(d32, float(Kl[0, 0]), float(Kl[1, 1]), float(Kl[0, 2]), float(Kl[1, 2]), 0.05, step)
            out.append((V, N, Kl, step))
            continue
        V = vertex_map(d, Kl)
        out.append((V, normal_map(V), Kl, 1))
    return out


@numba.njit(cache=True, fastmath=True, nogil=True)
def _grid_maps(d, fx, fy, cx, cy, max_jump, step):
    """Vertices and normals (as `_vertices` and `_normals(step)`) at pixels (step * i, step * j) only:
    (ceil(H / step), ceil(W / step), 3) each, the normal from the full-resolution neighbours."""
    h, w = d.shape
    hc, wc = (h + step - 1) // step, (w + step - 1) // step
    V = np.zeros((hc, wc, 3), np.float32)
    N = np.zeros((hc, wc, 3), np.float32)
    ifx, ify = np.float32(1.0 / fx), np.float32(1.0 / fy)
    fcx, fcy = np.float32(cx), np.float32(cy)
    for i in range(hc):
        y = i * step
        vy = (np.float32(y) - fcy) * ify
        for j in range(wc):
            x = j * step
            z = d[y, x]
            V[i, j, 0] = z * ((np.float32(x) - fcx) * ifx)
            V[i, j, 1] = z * vy
            V[i, j, 2] = z
            if y < step or x < step or y >= h - 1 or x >= w - 1 or z <= 0:
                continue
            zl, zr, zu, zd = d[y, x - 1], d[y, x + 1], d[y - 1, x], d[y + 1, x]
            if not _neighbours_smooth(z, zl, zr, zu, zd, max_jump * z):
                continue
            xl, xr = zl * ((np.float32(x - 1) - fcx) * ifx), zr * ((np.float32(x + 1) - fcx) * ifx)
            yl, yr = zl * vy, zr * vy
            vyu, vyd = (np.float32(y - 1) - fcy) * ify, (np.float32(y + 1) - fcy) * ify
            xc = (np.float32(x) - fcx) * ifx
            xu, xd = zu * xc, zd * xc
            yu, yd = zu * vyu, zd * vyd
            ax, ay, az = xr - xl, yr - yl, zr - zl
            bx, by, bz = xd - xu, yd - yu, zd - zu
            nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
            norm = np.sqrt(nx * nx + ny * ny + nz * nz)
            if norm == 0:
                continue
            if nx * V[i, j, 0] + ny * V[i, j, 1] + nz * z > 0:
                norm = -norm
            N[i, j, 0], N[i, j, 1], N[i, j, 2] = nx / norm, ny / norm, nz / norm
    return V, N


@numba.njit(cache=True, fastmath=True, nogil=True)
def _accumulate(Vs, Ns, T, Vt, Nt, fx, fy, cx, cy, dist_thr, cos_thr, huber, step=1):
    """One Gauss-Newton system A (6, 6), b (6,) for the twist (w, t); also inlier count and squared error.

    The 21 distinct entries of A and the 6 of b are summed in scalars (registers) rather than an array:
    about twice as fast as a 6x6 loop per pixel. Only every `step`-th pixel of every `step`-th row is used.
    """
    a00 = a01 = a02 = a03 = a04 = a05 = a11 = a12 = a13 = a14 = a15 = 0.0
    a22 = a23 = a24 = a25 = a33 = a34 = a35 = a44 = a45 = a55 = 0.0
    b0 = b1 = b2 = b3 = b4 = b5 = 0.0
    n_in = 0
    err2 = 0.0
    ht, wt = Vt.shape[0], Vt.shape[1]
    r00, r01, r02, t0 = T[0, 0], T[0, 1], T[0, 2], T[0, 3]
    r10, r11, r12, t1 = T[1, 0], T[1, 1], T[1, 2], T[1, 3]
    r20, r21, r22, t2 = T[2, 0], T[2, 1], T[2, 2], T[2, 3]
    d2 = dist_thr * dist_thr
    for y in range(0, Vs.shape[0], step):
        for x in range(0, Vs.shape[1], step):
            sz = Vs[y, x, 2]
            nsx, nsy, nsz = Ns[y, x, 0], Ns[y, x, 1], Ns[y, x, 2]
            if sz <= 0 or nsz == 0 and nsx == 0 and nsy == 0:
                continue
            vx, vy = Vs[y, x, 0], Vs[y, x, 1]
            px = r00 * vx + r01 * vy + r02 * sz + t0
            py = r10 * vx + r11 * vy + r12 * sz + t1
            pz = r20 * vx + r21 * vy + r22 * sz + t2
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
            if dx * dx + dy * dy + dz * dz > d2:
                continue
            sx = r00 * nsx + r01 * nsy + r02 * nsz
            sy = r10 * nsx + r11 * nsy + r12 * nsz
            sn = r20 * nsx + r21 * nsy + r22 * nsz
            if sx * nx + sy * ny + sn * nz < cos_thr:
                continue
            r = nx * dx + ny * dy + nz * dz
            wgt = 1.0 if abs(r) <= huber else huber / abs(r)
            # d r / d w = p x n, d r / d t = n   (left-multiplied increment exp([w, t]) T)
            j0 = py * nz - pz * ny
            j1 = pz * nx - px * nz
            j2 = px * ny - py * nx
            w0, w1, w2, w3, w4, w5 = wgt * j0, wgt * j1, wgt * j2, wgt * nx, wgt * ny, wgt * nz
            a00 += w0 * j0
            a01 += w0 * j1
            a02 += w0 * j2
            a03 += w0 * nx
            a04 += w0 * ny
            a05 += w0 * nz
            a11 += w1 * j1
            a12 += w1 * j2
            a13 += w1 * nx
            a14 += w1 * ny
            a15 += w1 * nz
            a22 += w2 * j2
            a23 += w2 * nx
            a24 += w2 * ny
            a25 += w2 * nz
            a33 += w3 * nx
            a34 += w3 * ny
            a35 += w3 * nz
            a44 += w4 * ny
            a45 += w4 * nz
            a55 += w5 * nz
            b0 += w0 * r
            b1 += w1 * r
            b2 += w2 * r
            b3 += w3 * r
            b4 += w4 * r
            b5 += w5 * r
            n_in += 1
            err2 += r * r
    A = np.array(
        [
            [a00, a01, a02, a03, a04, a05],
            [a01, a11, a12, a13, a14, a15],
            [a02, a12, a22, a23, a24, a25],
            [a03, a13, a23, a33, a34, a35],
            [a04, a14, a24, a34, a44, a45],
            [a05, a15, a25, a35, a45, a55],
        ]
    )
    b = np.array([b0, b1, b2, b3, b4, b5])
    return A, b, n_in, err2


@numba.njit(cache=True)
def _count_normals(N, step):
    """Pixels with a normal on the grid of every `step`-th pixel and row."""
    n = 0
    for y in range(0, N.shape[0], step):
        for x in range(0, N.shape[1], step):
            if N[y, x, 0] != 0 or N[y, x, 1] != 0 or N[y, x, 2] != 0:
                n += 1
    return n


def twist_to_se3(xi: np.ndarray) -> np.ndarray:
    """Exponential map of a twist (wx, wy, wz, tx, ty, tz) -> (4, 4)."""
    return _twist_to_se3(np.ascontiguousarray(xi, np.float64))


@numba.njit(cache=True, nogil=True)
def _twist_to_se3(xi):
    """`twist_to_se3`: R = I + a W + b W^2, t = (I + b W + c W^2) t_xi (Rodrigues; first order below 1e-12)."""
    w0, w1, w2 = xi[0], xi[1], xi[2]
    th = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    W = np.zeros((3, 3))
    W[0, 1], W[0, 2], W[1, 0], W[1, 2], W[2, 0], W[2, 1] = -w2, w1, w2, -w0, -w1, w0
    W2 = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            W2[i, j] = W[i, 0] * W[0, j] + W[i, 1] * W[1, j] + W[i, 2] * W[2, j]
    if th < 1e-12:
        a, bb, c, b2 = 1.0, 0.0, 0.0, 0.0  # R = I + W, V = I
    else:
        a, bb = np.sin(th) / th, (1 - np.cos(th)) / th**2
        c, b2 = (th - np.sin(th)) / th**3, bb
    T = np.eye(4)
    for i in range(3):
        for j in range(3):
            eye = 1.0 if i == j else 0.0
            T[i, j] = eye + a * W[i, j] + b2 * W2[i, j]
        v = 0.0
        for j in range(3):
            eye = 1.0 if i == j else 0.0
            v += (eye + bb * W[i, j] + c * W2[i, j]) * xi[3 + j]
        T[i, 3] = v
    return T


@numba.njit(cache=True, nogil=True)
def _solve6(A, b):
    """x with A x = b for A (6, 6), by Gaussian elimination with partial pivoting (LAPACK's gesv does the
    same: its values differ in the last bits); (x, False) when a pivot is exactly zero (singular)."""
    n = 6
    M = A.copy()
    x = b.copy()
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(M[i, k]) > abs(M[p, k]):
                p = i
        if M[p, k] == 0.0:
            return x, False
        if p != k:
            for j in range(n):
                M[k, j], M[p, j] = M[p, j], M[k, j]
            x[k], x[p] = x[p], x[k]
        for i in range(k + 1, n):
            f = M[i, k] / M[k, k]
            for j in range(k, n):
                M[i, j] -= f * M[k, j]
            x[i] -= f * x[k]
    for k in range(n - 1, -1, -1):
        s = x[k]
        for j in range(k + 1, n):
            s -= M[k, j] * x[j]
        x[k] = s / M[k, k]
    return x, True


@numba.njit(cache=True, nogil=True)
def _gauss_newton(Vs, Ns, T, Vt, Nt, fx, fy, cx, cy, dist_thr, cos_thr, huber, step, iters, stop_rot, stop_t):
    """Up to `iters` Gauss-Newton steps of one level from T (4, 4) ref_from_cam: (T, steps taken, inliers and
    squared error of the last step's system). A step needs 6 inliers and a regular system; the level stops
    when the update rotates less than stop_rot (radians) and translates less than stop_t (metres)."""
    T = T.copy()
    n_in, err2, done = 0, 0.0, 0
    for _ in range(iters):
        A, b, n_in, err2 = _accumulate(Vs, Ns, T, Vt, Nt, fx, fy, cx, cy, dist_thr, cos_thr, huber, step)
        done += 1
        if n_in < 6:
            break
        for i in range(6):
            A[i, i] += 1e-9
        xi, ok = _solve6(A, -b)
        if not ok:
            break
        T = _twist_to_se3(xi) @ T
        rot = np.sqrt(xi[0] * xi[0] + xi[1] * xi[1] + xi[2] * xi[2])
        tr = np.sqrt(xi[3] * xi[3] + xi[4] * xi[4] + xi[5] * xi[5])
        if rot < stop_rot and tr < stop_t:
            break
    return T, done, n_in, err2


@dataclass(frozen=True)
class ICPResult:
    """Estimated ref_from_cam (4, 4) and quality of the finest level."""

    ref_from_cam: np.ndarray
    inlier_fraction: float
    rms: float
    iterations: int
    ok: bool
    reason: str = ""


def _level(entry: tuple, lvl: int, cfg: ICPConfig) -> tuple[np.ndarray, np.ndarray, int]:
    """(vertices, normals, pixel step left to take) of a pyramid level under cfg's steps."""
    V, N = entry[0], entry[1]
    stride = entry[3] if len(entry) > 3 else 1
    want = max(1, cfg.fine_step if lvl == 0 else (cfg.coarse_step if lvl == 1 else cfg.coarsest_step))
    return V, N, max(1, want // stride)


def icp(
    source_pyramid: list,
    target_vertices: np.ndarray,
    target_normals: np.ndarray,
    K_target: np.ndarray,
    init_ref_from_cam: np.ndarray,
    cfg: ICPConfig | None = None,
) -> ICPResult:
    """Align the source pyramid (from `pyramid`) to the target maps seen by a camera with K_target.

    `init_ref_from_cam` (4, 4) is the initial guess (e.g. the previous frame's pose). Correspondences are
    found by projecting each transformed source vertex into the target map (projective association).
    `cfg`: default `ICPConfig()`.
    """
    cfg = ICPConfig() if cfg is None else cfg
    T = np.asarray(init_ref_from_cam, np.float64).copy()
    fx, fy, cx, cy = K_target[0, 0], K_target[1, 1], K_target[0, 2], K_target[1, 2]
    cos_thr = float(np.cos(np.radians(cfg.angle_threshold_deg)))
    stop_rot = float(np.radians(cfg.stop_rotation_deg))
    total_iters, n_in, err2 = 0, 0, 0.0
    levels = min(len(cfg.iterations), len(source_pyramid))
    for lvl in reversed(range(levels)):
        Vs, Ns, step = _level(source_pyramid[lvl], lvl, cfg)
        dist = cfg.dist_threshold * 2.0**lvl  # coarse levels reach further, fine levels reject more
        if cfg.iterations[lvl] <= 0:
            continue
        # the level's Gauss-Newton iterations in one compiled call (one Python round trip, not 3 a step)
        T, iters, n_in, err2 = _gauss_newton(
            Vs,
            Ns,
            T,
            target_vertices,
            target_normals,
            fx,
            fy,
            cx,
            cy,
            dist,
            cos_thr,
            cfg.huber * 2.0**lvl,
            step,
            cfg.iterations[lvl],
            stop_rot * cfg.stop_growth**lvl,
            cfg.stop_translation * cfg.stop_growth**lvl,
        )
        total_iters += iters
    # quality at the finest level: that of its last iteration, at the pose before its (last, small) update; a
    # pass of its own at the final pose cost a fifth of the ICP time
    Vs, Ns, step = _level(source_pyramid[0], 0, cfg)
    if levels == 0 or cfg.iterations[0] == 0:
        _, _, n_in, err2 = _accumulate(
            Vs, Ns, T, target_vertices, target_normals, fx, fy, cx, cy, cfg.dist_threshold, cos_thr, cfg.huber, step
        )
    n_valid = _count_normals(Ns, step)
    frac = n_in / max(n_valid, 1)
    rms = float(np.sqrt(err2 / max(n_in, 1)))
    reason = ""
    if frac < cfg.min_inlier_fraction:
        reason = f"only {frac:.0%} of pixels matched the model"
    elif rms > cfg.max_rms:
        reason = f"residual {rms * 100:.1f} cm"
    return ICPResult(T, frac, rms, total_iters, not reason, reason)
