"""Viewpoints around a mesh for a model-target map: directions on a sphere at several distances."""

from __future__ import annotations

import numpy as np

from ..geometry import cam_from_world_looking_at


def fibonacci_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (golden-angle spiral), z from +1 to -1."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def surface_centre_and_extent(
    vertices: np.ndarray, faces: np.ndarray, n: int = 20000, seed: int = 0
) -> tuple[np.ndarray, float]:
    """Robust centre (3,) and size of a surface: the median of area-uniform samples, and their median
    distance from it. A scene's far floor and walls hardly move either (a bounding box would be set by them).
    """
    v, f = np.asarray(vertices, float), np.asarray(faces, np.int64)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(f), size=n, p=area / area.sum())
    a, b = rng.random(n), rng.random(n)
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    t = tri[pick]
    pts = t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])
    centre = np.median(pts, axis=0)
    return centre, float(np.median(np.linalg.norm(pts - centre, axis=1)))


def view_poses(centre: np.ndarray, extent: float, n_directions: int, distances: tuple[float, ...]) -> list[np.ndarray]:
    """cam_from_world (4, 4) of cameras at `centre + d * extent * dir` looking at `centre`, for every
    direction of `fibonacci_directions(n_directions)` and every distance factor d. The image's up follows
    world +z, or +y for the directions near the poles (where +z is the viewing axis)."""
    out = []
    for d in distances:
        for u in fibonacci_directions(n_directions):
            up = (0.0, 0.0, 1.0) if abs(u[2]) < 0.95 else (0.0, 1.0, 0.0)
            out.append(cam_from_world_looking_at(centre + d * extent * u, centre, up))
    return out
