"""Fine relief for the generator (`synth --relief`): a carved panel on the back wall and a bark-like trunk.

Both carry relief of 0.5-3 cm over features 2-10 cm wide (ridges, bumps, hollows): what a mesh loses when
its cells are coarser than a few centimetres or its vertices are smoothed. World frame as in synth.scene
(metres, z up, back wall at y = WALL_Y facing -y). Built from their own seeded generator, so a scene
without relief stays byte for byte the same.
"""

from __future__ import annotations

import numpy as np
import trimesh

RELIEF_SEED = 20261223
"""Seed of the relief shapes and textures (own generator: the scene without relief is unchanged)."""

PANEL_X = (-0.6, 0.8)
PANEL_Z = (0.92, 1.62)
PANEL_DEPTH = 0.03
"""Carved panel on the back wall: x and z span (m) and the largest relief depth (m) towards the cameras."""

TRUNK_XY = (-0.92, 1.12)
TRUNK_RADIUS = 0.18
TRUNK_HEIGHT = 1.15
"""Trunk standing on the floor: centre (m), mean radius (m) and height (m)."""


def _bumps(rng: np.random.Generator, n: int, lo, hi, width: tuple[float, float], amp: tuple[float, float]):
    """n Gaussian bumps (+) and hollows (-): centres (n, 2) within lo..hi, sigmas (n,), signed amplitudes (n,)."""
    c = rng.uniform(lo, hi, (n, 2))
    s = rng.uniform(*width, n)
    a = rng.uniform(*amp, n) * rng.choice([-1.0, 1.0], n)
    return c, s, a


def _sum_bumps(p: np.ndarray, c: np.ndarray, s: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Height (M,) at points p (M, 2) of bumps centred at c (n, 2) with sigmas s (n,) and amplitudes a (n,)."""
    h = np.zeros(len(p))
    for ci, si, ai in zip(c, s, a):
        h += ai * np.exp(-np.sum((p - ci) ** 2, 1) / (2 * si**2))
    return h


def _grid_faces(rows: int, cols: int, wrap: bool = False) -> np.ndarray:
    """Triangles (F, 3) of a rows x cols vertex grid (row-major); `wrap` joins the last column to the first."""
    i, j = np.meshgrid(np.arange(rows - 1), np.arange(cols if wrap else cols - 1), indexing="ij")
    a = i * cols + j
    b = i * cols + (j + 1) % cols
    c, d = a + cols, b + cols
    return np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])


def relief_panel(rng: np.random.Generator, wall_y: float, spacing: float = 0.005) -> trimesh.Trimesh:
    """Heightfield on the back wall: raised bumps, hollows and grooves up to PANEL_DEPTH, tapering to the
    wall at its border (no side faces: it meets the wall), 1 mm in front of it; faces -y."""
    x = np.arange(PANEL_X[0], PANEL_X[1] + 1e-9, spacing)
    z = np.arange(PANEL_Z[0], PANEL_Z[1] + 1e-9, spacing)
    X, Z = np.meshgrid(x, z, indexing="ij")
    p = np.stack([X.ravel(), Z.ravel()], 1)
    lo, hi = (PANEL_X[0], PANEL_Z[0]), (PANEL_X[1], PANEL_Z[1])
    h = _sum_bumps(p, *_bumps(rng, 40, lo, hi, (0.02, 0.06), (0.008, 0.02)))
    # grooves: a few oblique sine ridges, 3-6 cm period (carving)
    for _ in range(3):
        ang, per, ph = rng.uniform(0, np.pi), rng.uniform(0.03, 0.06), rng.uniform(0, 2 * np.pi)
        h += 0.004 * np.sin(2 * np.pi * (p @ np.array([np.cos(ang), np.sin(ang)])) / per + ph)
    h = h - h.min()
    h = PANEL_DEPTH * h / max(h.max(), 1e-9)
    edge = np.minimum.reduce([p[:, 0] - lo[0], hi[0] - p[:, 0], p[:, 1] - lo[1], hi[1] - p[:, 1]])
    h *= np.clip(edge / 0.06, 0, 1) ** 2  # meets the wall at the border
    V = np.stack([p[:, 0], wall_y - 1e-3 - h, p[:, 1]], 1)
    F = _grid_faces(len(x), len(z))[:, ::-1]  # vertex (i, k) = x[i], z[k]; reversed: facing -y (the cameras)
    return trimesh.Trimesh(V, np.ascontiguousarray(F), process=False)


def relief_trunk(rng: np.random.Generator, spacing: float = 0.006) -> trimesh.Trimesh:
    """A closed trunk standing on the floor: radius TRUNK_RADIUS with vertical bark ridges (1-1.5 cm), knots
    and hollows (up to 3 cm deep, 3-8 cm wide) and a flat top; outward normals."""
    n_theta = int(round(2 * np.pi * TRUNK_RADIUS / spacing))
    n_z = int(round(TRUNK_HEIGHT / spacing)) + 1
    th = np.arange(n_theta) * 2 * np.pi / n_theta
    z = np.linspace(0.0, TRUNK_HEIGHT, n_z)
    T, Z = np.meshgrid(th, z, indexing="ij")
    arc = T * TRUNK_RADIUS  # surface coordinate along the circumference (m)
    wobble = 0.3 * np.sin(2 * np.pi * Z / rng.uniform(0.25, 0.4) + rng.uniform(0, 2 * np.pi))
    ridges = 0.012 * np.abs(np.sin(rng.integers(9, 14) * T + wobble))
    r = TRUNK_RADIUS - 0.006 + ridges
    circ = 2 * np.pi * TRUNK_RADIUS
    p = np.stack([arc.ravel(), Z.ravel()], 1)
    c, s, a = _bumps(rng, 24, (0, 0.1), (circ, TRUNK_HEIGHT - 0.1), (0.015, 0.04), (0.01, 0.03))
    bumps = np.zeros(len(p))
    for shift in (-circ, 0.0, circ):  # bumps wrap around the circumference
        bumps += _sum_bumps(p, c + [shift, 0.0], s, a)
    r = r + bumps.reshape(r.shape)
    cx, cy = TRUNK_XY
    V = np.stack([cx + r * np.cos(T), cy + r * np.sin(T), Z], -1).transpose(1, 0, 2).reshape(-1, 3)
    F = _grid_faces(n_z, n_theta, wrap=True)  # vertex (k, i) = z[k], theta[i]
    top_ring = (n_z - 1) * n_theta + np.arange(n_theta)
    bottom_ring = np.arange(n_theta)
    centre_top, centre_bottom = len(V), len(V) + 1
    V = np.vstack([V, [cx, cy, TRUNK_HEIGHT], [cx, cy, 0.0]])
    top = np.stack([top_ring, np.roll(top_ring, -1), np.full(n_theta, centre_top)], 1)
    bottom = np.stack([bottom_ring, np.full(n_theta, centre_bottom), np.roll(bottom_ring, -1)], 1)
    m = trimesh.Trimesh(V, np.vstack([F, top, bottom]), process=False)
    m.fix_normals()  # outward, consistent winding
    return m


def relief_parts(wall_y: float) -> list[tuple[str, trimesh.Trimesh]]:
    """[(name, mesh)] of the relief objects, world frame (see the module doc)."""
    rng = np.random.default_rng(RELIEF_SEED)
    return [("relief_panel", relief_panel(rng, wall_y)), ("relief_trunk", relief_trunk(rng))]
