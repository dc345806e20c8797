"""Pairwise depth: rectify a reference view with a partner, semi-global matching, disparity -> reference depth.

Rectification is done here (not cv2.stereoRectify) so that the reference is always the *left* camera:
the rectified x axis points along the baseline from the reference centre to the partner centre. Both
rectified cameras share the rotation `rect_from_world` and the intrinsics `K_rect`; the partner sits at
(B, 0, 0) in the reference's rectified frame, so disparity d = u_ref - u_partner = f B / Z_rect > 0.
All K here use the array-index pixel convention (see dense.views).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

MAX_CANVAS_GROWTH = 4.0  # a pair whose rectified canvas exceeds this many times the image area is skipped


@dataclass(frozen=True)
class RectifiedPair:
    """Homographies and shared intrinsics of a rectified (reference, partner) pair.

    H_ref, H_src : (3, 3) pixel of the original image -> pixel of the rectified canvas; K_rect : (3, 3);
    size : (width, height) of the canvas; baseline : distance between the centres (world units).
    """

    H_ref: np.ndarray
    H_src: np.ndarray
    K_rect: np.ndarray
    size: tuple[int, int]
    baseline: float


def _corners(w: int, h: int) -> np.ndarray:
    return np.array([[0, 0, 1], [w - 1, 0, 1], [w - 1, h - 1, 1], [0, h - 1, 1]], float).T


def _apply(H: np.ndarray, pts_h: np.ndarray) -> np.ndarray:
    q = H @ pts_h
    return q[:2] / q[2]


def rectify(
    K_ref, cam_from_world_ref, size_ref, K_src, cam_from_world_src, size_src, near: float = 0.0
) -> RectifiedPair | None:
    """Rectify a pair so that the reference is the left camera; None when the pair rectifies badly.

    The canvas spans the reference rows and, in x, the reference columns plus what a match can reach to
    their left: down to f B / near px when `near` > 0 (the partner's columns right of the reference are
    never matched and are cut).
    """
    R1, R2 = cam_from_world_ref[:3, :3], cam_from_world_src[:3, :3]
    c1 = -R1.T @ cam_from_world_ref[:3, 3]
    c2 = -R2.T @ cam_from_world_src[:3, 3]
    base = c2 - c1
    B = float(np.linalg.norm(base))
    if B < 1e-12:
        return None
    x = base / B
    z = R1[2] + R2[2]  # mean optical axis, world frame
    y = np.cross(z, x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    rect_from_world = np.stack([x, y, z])
    f = 0.5 * (K_ref[0, 0] + K_ref[1, 1])
    M1 = rect_from_world @ R1.T @ np.linalg.inv(K_ref)
    M2 = rect_from_world @ R2.T @ np.linalg.inv(K_src)
    c_ref, c_src = _corners(*size_ref), _corners(*size_src)
    if np.any((M1 @ c_ref)[2] <= 0) or np.any((M2 @ c_src)[2] <= 0):
        return None
    K0 = np.array([[f, 0, 0], [0, f, 0], [0, 0, 1.0]])
    p1, p2 = _apply(K0 @ M1, c_ref), _apply(K0 @ M2, c_src)
    x0, x1 = min(p1[0].min(), p2[0].min()), p1[0].max()
    if near > 0:
        x0 = max(x0, p1[0].min() - f * B / near - 2)
    y0, y1 = p1[1].min(), p1[1].max()
    w, h = int(np.ceil(x1 - x0)) + 1, int(np.ceil(y1 - y0)) + 1
    if w * h > MAX_CANVAS_GROWTH * size_ref[0] * size_ref[1]:
        return None
    K_rect = np.array([[f, 0, -x0], [0, f, -y0], [0, 0, 1.0]])
    return RectifiedPair(K_rect @ M1, K_rect @ M2, K_rect, (w, h), B)


def disparity_bounds(pair: RectifiedPair, near: float, far: float, max_disparities: int) -> tuple[int, int]:
    """(minDisparity, numDisparities) for StereoSGBM covering depths [near, far] (num a multiple of 16)."""
    fB = pair.K_rect[0, 0] * pair.baseline
    d_lo = int(np.floor(fB / far)) if far > 0 else 0
    d_hi = int(np.ceil(fB / max(near, 1e-9)))
    num = int(np.ceil(max(d_hi - d_lo, 16) / 16.0) * 16)
    cap = int(np.ceil(max_disparities / 16.0) * 16)
    if num > cap:  # keep the far end (most of a scene), lose the very near
        num = cap
    return max(d_lo, 0), num


def sgbm_disparity(
    left: np.ndarray, right: np.ndarray, min_disp: int, num_disp: int, block: int = 5, uniqueness: int = 5
) -> np.ndarray:
    """Disparity (H, W) float32 of the left image, NaN where invalid (left-right check, speckles, texture)."""
    cn = 1 if left.ndim == 2 else left.shape[2]
    m = cv2.StereoSGBM_create(
        minDisparity=min_disp,
        numDisparities=num_disp,
        blockSize=block,
        P1=8 * cn * block * block,
        P2=32 * cn * block * block,
        disp12MaxDiff=1,
        preFilterCap=31,
        uniquenessRatio=uniqueness,
        speckleWindowSize=80,
        speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    d = m.compute(left, right).astype(np.float32) / 16.0
    d[d < min_disp] = np.nan
    return d


def refine_disparity(
    left: np.ndarray, right: np.ndarray, disp: np.ndarray, window: int = 5, iterations: int = 2
) -> np.ndarray:
    """Sub-pixel refinement of a disparity map (H, W) float32 (NaN = invalid) by 1-D Lucas-Kanade.

    StereoSGBM's own sub-pixel step locks to integers (figures in docs/design-notes.md). Here each disparity is moved by the Gauss-Newton step that minimises the squared
    difference between left(x) and right(x - d) over a window x window patch, twice. Steps over 1 px are
    rejected (the pixel keeps its SGBM value).
    """
    h, w = disp.shape
    L = left.astype(np.float32)
    R = right.astype(np.float32)
    gx = cv2.Sobel(R, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8.0)
    xs = np.arange(w, dtype=np.float32)[None, :]
    ys = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w))
    ok = np.isfinite(disp)
    d = np.where(ok, disp, np.float32(0)).astype(np.float32, copy=False)
    # the same float32 arithmetic as the formulas below, in place: a pair's canvas is about a million pixels
    mx, prod, step, big = (np.empty((h, w), t) for t in (np.float32, np.float32, np.float32, bool))
    for _ in range(iterations):
        np.subtract(xs, d, out=mx)  # mx = x - d
        Rw = cv2.remap(R, mx, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        Gw = cv2.remap(gx, mx, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        e = np.subtract(Rw, L, out=Rw)
        num = cv2.boxFilter(np.multiply(Gw, e, out=prod), -1, (window, window), normalize=False)
        den = cv2.boxFilter(np.multiply(Gw, Gw, out=prod), -1, (window, window), normalize=False)
        with np.errstate(divide="ignore", invalid="ignore"):
            np.divide(num, den, out=step)
        step[den <= 1e-3] = 0  # step = num / den where den > 1e-3, else 0
        step[np.greater(np.abs(step, out=prod), 1.0, out=big)] = 0
        np.add(d, step, out=d)
    out = d
    out[~ok] = np.nan
    bad = ok & (np.abs(out - disp) > 1.0)
    out[bad] = disp[bad]
    return out


def pair_depth(
    img_ref: np.ndarray,
    img_src: np.ndarray,
    K_ref,
    cam_from_world_ref,
    K_src,
    cam_from_world_src,
    near: float,
    far: float,
    max_disparities: int = 192,
    block: int = 5,
    uniqueness: int = 5,
    match_scale: float = 1.0,
) -> np.ndarray | None:
    """Depth (H, W) float32 of the reference image from one partner (NaN where unknown), or None.

    img_ref, img_src : (H, W) uint8 grey images at the scale of K_ref / K_src. Depth is along the
    reference optical axis, in world units. With `match_scale` < 1 the semi-global matching runs on the
    rectified pair resized by it (its cost is pixels x disparities) and the sub-pixel refinement on the
    pair at full size, from that disparity brought back up.
    """
    h, w = img_ref.shape[:2]
    pair = rectify(K_ref, cam_from_world_ref, (w, h), K_src, cam_from_world_src, img_src.shape[1::-1], near)
    if pair is None:
        return None
    W, H = pair.size
    left = cv2.warpPerspective(img_ref, pair.H_ref, (W, H), flags=cv2.INTER_LINEAR)
    right = cv2.warpPerspective(img_src, pair.H_src, (W, H), flags=cv2.INTER_LINEAR)
    d0, nd = disparity_bounds(pair, near, far, max_disparities)
    if match_scale < 1:
        Ws, Hs = max(int(round(W * match_scale)), 1), max(int(round(H * match_scale)), 1)
        sx = Ws / W  # x' + 0.5 = sx (x + 0.5) in both images: disparities scale by sx
        small = [cv2.resize(im, (Ws, Hs), interpolation=cv2.INTER_AREA) for im in (left, right)]
        d0s, nds = int(np.floor(d0 * sx)), int(np.ceil(nd * sx / 16.0) * 16)
        coarse = resize_depth(sgbm_disparity(*small, d0s, nds, block, uniqueness), (W, H)) / sx
    else:
        coarse = sgbm_disparity(left, right, d0, nd, block, uniqueness)
    disp = refine_disparity(left, right, coarse)
    # every reference pixel: its place on the rectified canvas, and the homogeneous scale w of H_ref
    q = pair.H_ref @ _pixel_grid(w, h)
    qx, qy = (q[0] / q[2]).reshape(h, w).astype(np.float32), (q[1] / q[2]).reshape(h, w).astype(np.float32)
    valid = np.isfinite(disp).astype(np.float32)
    d_lin = cv2.remap(np.nan_to_num(disp), qx, qy, cv2.INTER_LINEAR, borderValue=0)
    v_lin = cv2.remap(valid, qx, qy, cv2.INTER_LINEAR, borderValue=0)
    d_near = cv2.remap(disp, qx, qy, cv2.INTER_NEAREST, borderValue=np.nan)
    d_ref = np.where(v_lin > 0.999, d_lin / np.maximum(v_lin, 1e-6), d_near)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = pair.K_rect[0, 0] * pair.baseline / (d_ref * q[2].reshape(h, w))
    depth[~(depth > 0) | (d_ref <= 0)] = np.nan
    return depth.astype(np.float32)


@functools.lru_cache(maxsize=4)
def _pixel_grid(w: int, h: int) -> np.ndarray:
    """(3, h w) float64, read-only: every pixel (u, v, 1) of a w x h image, row by row (a view's pairs share it)."""
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    g = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)])
    g.flags.writeable = False
    return g


def resize_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Depth (H, W) float32 (NaN = unknown) resized to `size` (width, height): bilinear where the four
    nearest depths are known, the nearest depth elsewhere (no depth made up next to an unknown one)."""
    if depth.shape[::-1] == tuple(size):
        return depth
    valid = np.isfinite(depth).astype(np.float32)
    d_lin = cv2.resize(np.nan_to_num(depth, nan=0.0), size, interpolation=cv2.INTER_LINEAR)
    v_lin = cv2.resize(valid, size, interpolation=cv2.INTER_LINEAR)
    d_near = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
    return np.where(v_lin > 0.999, d_lin / np.maximum(v_lin, 1e-6), d_near).astype(np.float32)


def _nanmedian0(D: np.ndarray) -> np.ndarray:
    """np.nanmedian(D, axis=0) for a few layers, without a warning per all-NaN pixel (NaN there)."""
    S = np.sort(D, axis=0)  # NaN last
    k = np.isfinite(D).sum(0)
    lo = np.take_along_axis(S, np.maximum((k - 1) // 2, 0)[None], 0)[0]
    hi = np.take_along_axis(S, np.maximum(k // 2, 0)[None], 0)[0]
    out = 0.5 * (lo + hi)
    out[k == 0] = np.nan
    return out


def combine_pairs(depths: list[np.ndarray], tol: float, lone_pair: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel consensus of pairwise depths (N, H, W): (depth (H, W) float32, confidence (H, W) float32).

    The depth is the mean of the pairs agreeing (relative `tol`) with the median of the valid ones;
    confidence = agreeing pairs / pairs. With two or more pairs a pixel needs two agreeing pairs, so a
    depth from a single pair survives only when it is the only pair at all, or, with `lone_pair`, when
    every other pair is unknown at that pixel (no pair contradicts it): pixels only one partner sees, near
    the image border or on a side the other partners see occluded or edge-on.
    """
    D = np.stack(depths).astype(np.float32)
    n = D.shape[0]
    with np.errstate(all="ignore"):
        med = _nanmedian0(D) if n > 1 else D[0]
        agree = np.abs(D - med) <= tol * med
        cnt = agree.sum(0)
        depth = np.where(cnt > 0, np.nansum(np.where(agree, D, 0), 0) / np.maximum(cnt, 1), np.nan)
    need = 1 if n == 1 else 2
    alone = lone_pair & (np.isfinite(D).sum(0) == 1) if n > 1 else np.zeros(cnt.shape, bool)
    depth[(cnt < need) & ~alone] = np.nan
    conf = (cnt / n).astype(np.float32)
    conf[~np.isfinite(depth)] = 0
    return depth.astype(np.float32), conf
