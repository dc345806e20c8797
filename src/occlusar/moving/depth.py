"""How near a thing that is not in the reconstruction is: the contact rule.

A person, a pet or a door stands in the scene. Where the bottom of a foreground blob (along the scene's up
axis, as the image shows it) rests on a reconstructed surface that faces up (the floor, a table), the thing
is taken to stand there: a vertical plane through that contact point, facing the camera, gives the depth of
each of its pixels (its vertical extent). Where no such contact is visible (the blob's bottom leaves the
region or the image, or what lies below it is not an upward-facing surface), the thing is taken to be in
front of everything, as phone AR treats people without depth. A virtual pixel is hidden where the thing is
nearer than the virtual surface.

Pure numpy / OpenCV; depths are z along the optical axis, cameras in COLMAP's pixel convention.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from occlusar.moving.medians import median_last

IN_FRONT = 0.0
"""Depth of a blob without a visible contact: nearer than anything."""
NO_MOVER = np.inf
"""Depth where there is no blob."""


@dataclass(frozen=True)
class Blob:
    """One foreground blob: its pixel count, whether a contact was found, the contact (3,) world point."""

    pixels: int
    contact: np.ndarray | None
    depth_median: float


def down_direction(K: np.ndarray, cam_from_world: np.ndarray, up: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(2,) unit image direction of the scene's down (-up) at pinhole pixel `uv` (2,)."""
    R = cam_from_world[:3, :3]
    x = np.linalg.solve(K, np.array([uv[0], uv[1], 1.0]))
    x2 = x + 0.05 * (R @ -np.asarray(up, float))
    if x2[2] <= 1e-6:
        return np.array([0.0, 1.0])
    p2 = (K @ x2)[:2] / (K @ x2)[2]
    d = p2 - uv
    n = np.linalg.norm(d)
    return np.array([0.0, 1.0]) if n < 1e-9 else d / n


def _homogeneous(uv: np.ndarray) -> np.ndarray:
    """(N, 3) float64 [u, v, 1] of pixels uv (N, 2) (`np.c_[uv, 1]` without its index machinery)."""
    out = np.ones((len(uv), 3))
    out[:, :2] = uv
    return out


def _world_points(
    uv: np.ndarray, z: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray, K_inv: np.ndarray | None = None
) -> np.ndarray:
    """World points (N, 3) of pinhole pixels uv (N, 2) at depths z (N,); `K_inv`: K's inverse, if known."""
    rays = _homogeneous(uv) @ (np.linalg.inv(K) if K_inv is None else K_inv).T
    Xc = rays * z[:, None]
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    return (Xc - t) @ R


def upward_at(
    plate_depth: np.ndarray,
    pinhole_uv: np.ndarray,
    K,
    cfw,
    up,
    ys: np.ndarray,
    xs: np.ndarray,
    r: int = 3,
    min_cos: float = 0.75,
    K_inv: np.ndarray | None = None,
) -> np.ndarray:
    """(N,) bool: whether the plate's surface faces up (its normal within ~40 deg of `up`) at the pixels
    (ys, xs) (N,), from the world points of the pixels `r` above, below, left and right of each (edges
    clamped; no depth there: False). Only those pixels are unprojected: a blob's probes are a few dozen."""
    h, w = plate_depth.shape
    ys, xs = np.asarray(ys, int), np.asarray(xs, int)
    yu, yd = np.clip(ys - r, 0, h - 1), np.clip(ys + r, 0, h - 1)
    xl, xr = np.clip(xs - r, 0, w - 1), np.clip(xs + r, 0, w - 1)
    qy = np.concatenate([yu, yd, ys, ys])
    qx = np.concatenate([xs, xs, xl, xr])
    z = plate_depth[qy, qx].astype(np.float64)
    P = _world_points(pinhole_uv[qy, qx], z, K, cfw, K_inv).reshape(4, len(ys), 3)
    a, b = P[1] - P[0], P[3] - P[2]
    # the cross product written out (np.cross's axis handling costs more than the products at these sizes)
    n = np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        -1,
    )
    ok = (z.reshape(4, -1) > 0).all(0)
    norm = np.linalg.norm(n, axis=-1)
    return ok & (norm > 0) & (np.abs(n @ np.asarray(up, float)) >= min_cos * np.maximum(norm, 1e-30))


def _contact(
    ys: np.ndarray,
    xs: np.ndarray,
    mask: np.ndarray,
    plate_depth: np.ndarray,
    pinhole_uv: np.ndarray,
    K: np.ndarray,
    K_inv: np.ndarray,
    cam_from_world: np.ndarray,
    up: np.ndarray,
    probe_px: tuple[int, int],
    min_contact: float,
) -> np.ndarray | None:
    """The contact (3,) world point of the thing whose pixels are (ys, xs) (N,), or None: probes walk down
    from its bottom pixels (along the image's down at its median pixel); the first pixel off the `mask`
    with a plate depth decides (a contact when its surface faces up); leaving the region first: nothing
    below is seen. A contact needs at least `min_contact` of the bottom pixels to reach one."""
    h, w = mask.shape
    cy, cx = int(median_last(ys)), int(median_last(xs))
    d = down_direction(K, cam_from_world, up, pinhole_uv[cy, cx])
    s = xs * d[0] + ys * d[1]
    bottom = s > s.max() - 3.0
    by, bx = ys[bottom], xs[bottom]
    # every probe's steps at once (S, N): a probe is decided at its first step off the mask with a plate depth,
    # before any step leaves the region (then nothing below is seen)
    steps = np.arange(probe_px[0], probe_px[1] + 1)[:, None]
    qy, qx = np.rint(by + steps * d[1]).astype(int), np.rint(bx + steps * d[0]).astype(int)
    alive = np.logical_and.accumulate((qy >= 0) & (qy < h) & (qx >= 0) & (qx < w), axis=0)
    cy_, cx_ = np.clip(qy, 0, h - 1), np.clip(qx, 0, w - 1)
    decide = alive & ~mask[cy_, cx_] & (plate_depth[cy_, cx_] > 0)
    decided = decide.any(0)
    first = np.argmax(decide, axis=0)[decided]
    qy_hit, qx_hit = cy_[first, decided], cx_[first, decided]
    hit = np.zeros(len(by), bool)
    if decided.any():
        hit[decided] = upward_at(plate_depth, pinhole_uv, K, cam_from_world, up, qy_hit, qx_hit, K_inv=K_inv)
    qy_hit, qx_hit = qy_hit[hit[decided]], qx_hit[hit[decided]]
    if hit.sum() < max(1, min_contact * bottom.sum()):
        return None
    P = _world_points(pinhole_uv[qy_hit, qx_hit], plate_depth[qy_hit, qx_hit], K, cam_from_world, K_inv)
    return median_last(np.ascontiguousarray(P.T))  # each coordinate's median over the points


def _plane_depth(
    contact: np.ndarray, ys: np.ndarray, xs: np.ndarray, pinhole_uv, K_inv, cam_from_world, up
) -> np.ndarray | None:
    """(N,) float32 depth of pixels (ys, xs) on the vertical plane through `contact` (3,) facing the camera
    (IN_FRONT where the ray misses it); None when the camera stands above the contact (no such plane)."""
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    normal = -R.T @ t - contact
    normal -= (normal @ up) * up  # vertical plane: its normal is horizontal, towards the camera
    if np.linalg.norm(normal) <= 1e-9:
        return None
    nc = R @ (normal / np.linalg.norm(normal))
    rays = _homogeneous(pinhole_uv[ys, xs]) @ K_inv.T
    denom = rays @ nc
    z = (nc @ (R @ contact + t)) / np.where(np.abs(denom) > 1e-9, denom, np.nan)
    return np.where(np.isfinite(z) & (z > 0), z, IN_FRONT).astype(np.float32)


def column_groups(ys: np.ndarray, xs: np.ndarray, jump: float) -> list[np.ndarray]:
    """The pixels (ys, xs) (N,) of one blob split into runs of adjacent image columns whose lowest pixel
    steps by at most `jump` pixels from one column to the next: (indices into ys) per run, left to right.
    Two upright things side by side in the image, one standing farther up the picture than the other
    reaches down (a near one cut by the frame's bottom, a farther one on the floor), are one blob whose
    columns' bottoms jump where one ends and the other begins."""
    x0 = xs.min()
    cols = xs - x0
    bottom = np.full(cols.max() + 1, -1, np.int64)
    np.maximum.at(bottom, cols, ys)
    present = bottom >= 0
    step = np.ones(len(bottom), bool)  # a run starts at the first column, after a gap, or after a jump
    step[1:] = ~present[:-1] | (np.abs(np.diff(bottom)) > jump)
    run = np.cumsum(step) - 1
    order = np.argsort(run[cols], kind="stable")
    ordered = run[cols][order]
    starts = np.flatnonzero(ordered[1:] != ordered[:-1]) + 1  # where each run after the first begins
    return np.split(order, starts)


def blob_depths(
    mask: np.ndarray,
    plate_depth: np.ndarray,
    pinhole_uv: np.ndarray,
    K: np.ndarray,
    cam_from_world: np.ndarray,
    up,
    probe_px: tuple[int, int] = (3, 10),
    min_contact: float = 0.4,
    split_jump: float = 0.0,
    split_min_share: float = 0.2,
) -> tuple[np.ndarray, list[Blob]]:
    """Per-pixel depth (h, w) float32 of the foreground blobs of one region, and the blobs.

    mask: (h, w) bool foreground of the region; plate_depth: (h, w) float32 z of the reconstructed scene
    there (0 = none); pinhole_uv: (h, w, 2) float64 pinhole pixel coordinates (COLMAP convention) of the
    region's pixels (the frame's pixels undistorted); K: (3, 3) of that pinhole camera; cam_from_world:
    (4, 4); up: (3,) the scene's up, world frame. Returns NO_MOVER (inf) off the blobs, IN_FRONT (0) on a
    blob without a visible contact, else the depth of the contact's vertical plane (module docstring).
    Probes step `probe_px` pixels beyond each bottom pixel along the image's down; a contact needs at least
    `min_contact` of the bottom pixels to reach an upward-facing surface.

    split_jump > 0: a blob without a contact is looked at again as runs of columns (`column_groups`, the
    lowest pixel stepping by more than this share of the blob's height between runs): each run that has a
    contact of its own gets its plane's depth, the others stay in front. The blob's `contact` is then the
    first run's that has one. A blob with a contact is looked at the same way: the runs other than the one
    holding its lowest pixel, at least `split_min_share` of its width, get their own contact's plane where
    they have one (a thing standing farther back beside a nearer one), else keep the blob's.
    """
    import cv2

    up = np.asarray(up, float) / np.linalg.norm(up)
    out = np.full(mask.shape, NO_MOVER, np.float32)
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    blobs = []
    K_inv = np.linalg.inv(K)
    args = (mask, plate_depth, pinhole_uv, K, K_inv, cam_from_world, up, probe_px, min_contact)
    for k in range(1, n):
        ys, xs = np.nonzero(labels == k)
        contact = _contact(ys, xs, *args)
        depth = None
        if contact is not None:
            depth = _plane_depth(contact, ys, xs, pinhole_uv, K_inv, cam_from_world, up)
            contact = None if depth is None else contact
        groups = column_groups(ys, xs, split_jump * (ys.max() - ys.min() + 1)) if split_jump > 0 else []
        if contact is None:
            depth = np.full(len(ys), IN_FRONT, np.float32)
            for g in groups if len(groups) > 1 else []:
                c = _contact(ys[g], xs[g], *args)
                z = None if c is None else _plane_depth(c, ys[g], xs[g], pinhole_uv, K_inv, cam_from_world, up)
                if z is not None:
                    depth[g] = z
                    contact = c if contact is None else contact
        elif len(groups) > 1:
            # a thing standing farther back beside a nearer one, found as one blob: the blob's contact is
            # the nearer one's (its bottom is the lowest); the other runs of columns, whose bottoms stand
            # higher up the picture, are placed on contacts of their own where they have one. Only runs
            # at least `split_min_share` of the blob's width: a slanted or rounded corner of one outline
            # splits into runs of 1-5 columns, whose probes land on the thing's own unfound pixels (the
            # plate shows the floor behind it there: a contact too far back)
            lowest = int(np.argmax(ys))
            width = xs.max() - xs.min() + 1
            for g in groups:
                if np.any(g == lowest) or xs[g].max() - xs[g].min() + 1 < split_min_share * width:
                    continue
                c = _contact(ys[g], xs[g], *args)
                z = None if c is None else _plane_depth(c, ys[g], xs[g], pinhole_uv, K_inv, cam_from_world, up)
                if z is not None:
                    depth[g] = z
        out[ys, xs] = depth
        blobs.append(Blob(len(ys), contact, float(median_last(depth))))
    return out, blobs


def pinhole_grid(x0: int, y0: int, w: int, h: int) -> np.ndarray:
    """(h, w, 2) float64 pinhole pixel coordinates (COLMAP: centre of pixel (r, c) at (c+0.5, r+0.5)) of the
    region at (x0, y0) of an undistorted frame."""
    u, v = np.meshgrid(np.arange(x0, x0 + w) + 0.5, np.arange(y0, y0 + h) + 0.5)
    return np.stack([u, v], -1)
