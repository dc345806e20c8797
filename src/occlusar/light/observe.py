"""Observations for the light estimate: surface points of the mesh seen in photos, with their radiance.

Pixels are drawn at random in each photo (seeded), cast onto the mesh (`view.raycast.MeshCaster`) for the
point and its face normal (turned towards the camera), and read from the photo decoded to linear radiance
and divided by the photo's exposure relative to the others (EXIF `exposure_factor`). Pixels near the mesh's
depth edges (a colour mixed from two surfaces), grazing views and clipped colours are left out.
"""

from __future__ import annotations

import numpy as np

from .model import to_linear

GRAZING_COS = 0.25
"""Views more oblique than this (|cos| between ray and normal) are left out."""
CLIPPED = 250
"""An 8-bit channel at or above this is clipped: not a radiance."""


def exposure_factor(path) -> float | None:
    """ExposureTime x ISO / FNumber^2 from a photo's EXIF (relative exposure), None when absent."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            ifd = im.getexif().get_ifd(0x8769)
    except (OSError, ValueError):
        return None
    t, n, iso = ifd.get(0x829A), ifd.get(0x829D), ifd.get(0x8827)
    try:
        t, n = float(t), float(n)
        iso = float(iso[0] if isinstance(iso, (tuple, list)) else iso)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return t * iso / (n * n) if t > 0 and n > 0 and iso > 0 else None


def observe_view(
    caster,
    K: np.ndarray,
    cam_from_world: np.ndarray,
    rgb8: np.ndarray,
    n: int,
    rng: np.random.Generator,
    exposure: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Up to `n` observations of one photo: radiance (M, 3) linear / exposure, points (M, 3), normals (M, 3).

    K (3, 3) in COLMAP's pixel convention (pixel (r, c) centre at (c + 0.5, r + 0.5)), cam_from_world (4, 4),
    rgb8 (H, W, 3) uint8 of that camera.
    """
    h, w = rgb8.shape[:2]
    m = 4 * n  # drawn; about a quarter survive on a typical view
    px = rng.integers(2, w - 2, m)
    py = rng.integers(2, h - 2, m)
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    origin = -R.T @ t
    Kinv = np.linalg.inv(K)

    def cast(dx, dy):
        d = np.c_[px + 0.5 + dx, py + 0.5 + dy, np.ones(m)] @ Kinv.T @ R  # world, camera z = 1
        tt, nn = caster.cast(np.broadcast_to(origin, d.shape), d)
        return tt, nn, d

    t0, nrm, d = cast(0, 0)
    ok = np.isfinite(t0)
    for dx, dy in ((2, 0), (-2, 0), (0, 2), (0, -2)):  # no depth edge within 2 px
        ti, _, _ = cast(dx, dy)
        ok &= np.isfinite(ti) & (np.abs(np.where(np.isfinite(ti), ti, 0) - np.where(ok, t0, 0)) < 0.03 * t0)
    unit = d / np.linalg.norm(d, axis=1, keepdims=True)
    cos = np.sum(nrm * unit, axis=1)
    nrm = np.where((cos > 0)[:, None], -nrm, nrm)
    ok &= np.abs(cos) > GRAZING_COS
    col = rgb8[py, px]
    ok &= col.max(axis=1) < CLIPPED
    idx = np.nonzero(ok)[0][:n]
    pts = origin + d[idx] * t0[idx, None]
    return to_linear(col[idx]).astype(np.float64) / exposure, pts, nrm[idx]
