"""Is a key light seen from a surface point? Shadow rays against a triangle mesh (`view.raycast.MeshCaster`).

A light of non-zero size is sampled on its disc (a sun: a cone of angular radius `size`; a lamp: a ball of
radius `size` metres), so a penumbra comes out as the fraction of unblocked samples.
"""

from __future__ import annotations

import numpy as np

from ..view.raycast import MeshCaster
from .model import KeyLight


class ShadowRays:
    """Occlusion tests of one mesh: vertices (V, 3), faces (F, 3), world frame."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.caster = MeshCaster(vertices, faces)

    def visibility(
        self,
        points: np.ndarray,
        normals: np.ndarray,
        key: KeyLight,
        samples: int = 1,
        seed: int = 0,
        offset: float = 2e-3,
        sample: int | None = None,
    ) -> np.ndarray:
        """(N,) float32 fraction of the light seen from points (N, 3), lifted `offset` along normals (N, 3).

        With `samples` > 1 the samples are spread over the light's disc (stratified, seeded: the same call
        gives the same penumbra); `sample` casts that one of them only (0 or 1 per point).
        """
        pts = np.asarray(points, np.float64) + offset * np.asarray(normals, np.float64)
        n = len(pts)
        if n == 0:
            return np.zeros(0, np.float32)
        seen = np.zeros(n, np.float32)
        offsets = _disc_offsets(samples, seed)
        offsets = offsets if sample is None else offsets[sample : sample + 1]
        for off in offsets:
            rays = np.empty((n, 6), np.float32)
            rays[:, :3] = pts
            if key.kind == "point":
                target = np.asarray(key.position, np.float64) + key.size * _in_plane(
                    np.asarray(key.position) - pts.mean(0), off
                )
                rays[:, 3:] = target - pts  # t in units of the distance to the lamp
                hit = self.caster.cast_rays(rays)["t_hit"] < 0.999
            else:
                d = np.asarray(key.direction, np.float64)
                d = d + np.tan(key.size) * _in_plane(d, off)
                rays[:, 3:] = d / np.linalg.norm(d)
                hit = np.isfinite(self.caster.cast_rays(rays)["t_hit"])
            seen += ~hit
        return seen / len(offsets)

    def hard_visibility(
        self, points: np.ndarray, normals: np.ndarray, keys: list[KeyLight], offset: float = 2e-3
    ) -> np.ndarray:
        """(K, N) bool: each key light's centre seen from points (N, 3) (one shadow ray each, one cast for all)."""
        pts = np.asarray(points, np.float64) + offset * np.asarray(normals, np.float64)
        n = len(pts)
        rays = np.empty((len(keys) * n, 6), np.float32)
        far = np.empty(len(keys) * n, np.float32)
        for j, key in enumerate(keys):
            sl = slice(j * n, (j + 1) * n)
            rays[sl, :3] = pts
            if key.kind == "point":
                rays[sl, 3:] = np.asarray(key.position) - pts
                far[sl] = 0.999
            else:
                rays[sl, 3:] = np.asarray(key.direction, np.float64)
                far[sl] = np.inf
        t = self.caster.cast_rays(rays)["t_hit"] if len(rays) else np.zeros(0, np.float32)
        return (t >= far).reshape(len(keys), n)


def _disc_offsets(samples: int, seed: int) -> np.ndarray:
    """(S, 2) points in the unit disc: the centre for one sample, else a seeded stratified spiral."""
    if samples <= 1:
        return np.zeros((1, 2))
    rng = np.random.default_rng(seed)
    k = np.arange(samples) + rng.uniform(0, 1, samples)
    r = np.sqrt(k / samples)
    a = k * 2.399963 + rng.uniform(0, 2 * np.pi)  # golden angle
    return np.stack([r * np.cos(a), r * np.sin(a)], 1)


def _in_plane(axis: np.ndarray, off: np.ndarray) -> np.ndarray:
    """(3,) the 2-D disc offset `off` in the plane normal to `axis`."""
    a = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    u = np.cross(a, [0.0, 0.0, 1.0] if abs(a[2]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    return off[0] * u + off[1] * np.cross(a, u)
