"""Is a key light seen from a surface point? Shadow rays against a triangle mesh (`view.raycast.MeshCaster`).

A light of non-zero size is sampled on its disc (a sun: a cone of angular radius `size`; a lamp: a ball of
radius `size` metres), so a penumbra comes out as the fraction of unblocked samples.

A shadow ray asks only whether anything lies between the point and the light, so the rays go to embree's
any-hit query (Open3D's `test_occlusions`), which stops at the first face found, not to the closest-hit
`cast_rays`: the same answer for every ray (embree tests each face with the same intersector; a hit counts
at t in (0, tfar]), about a quarter less CPU. The points are cast in a spatial (Morton) order, so that
neighbouring rays walk the same BVH nodes: another fifth less. Each ray's answer does not depend on the order.
"""

from __future__ import annotations

import numpy as np

from ..view.raycast import MeshCaster
from .model import KeyLight

LAMP_FAR = np.nextafter(np.float32(0.999), np.float32(0))
"""A lamp's shadow ray (direction = lamp - point, t in units of that distance) is blocked by a hit at
t < 0.999 (float32): at most this, the largest float32 below 0.999 (the any-hit query counts t <= tfar)."""


class ShadowRays:
    """Occlusion tests of one mesh: vertices (V, 3), faces (F, 3), world frame."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.caster = MeshCaster(vertices, faces)
        self._orders: dict = {}  # (N, hash of the points) -> their Morton order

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
        offsets = _disc_offsets(samples, seed)
        offsets = offsets if sample is None else offsets[sample : sample + 1]
        centre = pts.mean(0)  # of the points as given (a sum's rounding follows its order)
        order = self._order(pts)
        pts = pts[order]
        rays = np.empty((len(offsets), n, 6), np.float32)  # every sample's rays in one query
        rays[:, :, :3] = pts
        for i, off in enumerate(offsets):
            if key.kind == "point":
                target = np.asarray(key.position, np.float64) + key.size * _in_plane(
                    np.asarray(key.position) - centre, off
                )
                rays[i, :, 3:] = target - pts  # t in units of the distance to the lamp
            else:
                d = np.asarray(key.direction, np.float64)
                d = d + np.tan(key.size) * _in_plane(d, off)
                rays[i, :, 3:] = d / np.linalg.norm(d)
        hit = self.caster.occluded(rays.reshape(-1, 6), LAMP_FAR if key.kind == "point" else np.inf).reshape(
            len(offsets), n
        )
        seen = np.zeros(n, np.float32)
        for h in hit:  # sample by sample, as the sum was always taken
            seen += ~h
        out = np.empty(n, np.float32)
        out[order] = seen / len(offsets)
        return out

    def hard_visibility(
        self, points: np.ndarray, normals: np.ndarray, keys: list[KeyLight], offset: float = 2e-3
    ) -> np.ndarray:
        """(K, N) bool: each key light's centre seen from points (N, 3) (one shadow ray each, one cast for all)."""
        pts = np.asarray(points, np.float64) + offset * np.asarray(normals, np.float64)
        n = len(pts)
        seen = np.zeros((len(keys), n), bool)
        if n == 0:
            return seen
        order = self._order(pts)
        pts = pts[order]
        for kind, far in (("point", LAMP_FAR), ("directional", np.inf)):  # one query per kind: its own tfar
            js = [j for j, key in enumerate(keys) if (key.kind == "point") == (kind == "point")]
            if not js:
                continue
            rays = np.empty((len(js), n, 6), np.float32)
            rays[:, :, :3] = pts
            for i, j in enumerate(js):
                if kind == "point":
                    rays[i, :, 3:] = np.asarray(keys[j].position) - pts
                else:
                    rays[i, :, 3:] = np.asarray(keys[j].direction, np.float64)
            seen[np.ix_(js, order)] = ~self.caster.occluded(rays.reshape(-1, 6), far).reshape(len(js), n)
        return seen

    def _order(self, pts: np.ndarray) -> np.ndarray:
        """(N,) a Morton (z-curve) order of points (N, 3); the searches ask about the same points again and
        again, so the last few orders are kept."""
        tag = (len(pts), hash(pts.tobytes()))
        if tag not in self._orders:
            if len(self._orders) >= 4:
                self._orders.pop(next(iter(self._orders)))
            self._orders[tag] = _morton_order(pts)
        return self._orders[tag]


def _morton_order(pts: np.ndarray, bits: int = 10) -> np.ndarray:
    """(N,) indices sorting points (N, 3) along a z-curve over their bounding box (`bits` per axis)."""
    lo = pts.min(0)
    q = ((pts - lo) * ((2**bits - 1) / max(float(np.ptp(pts, 0).max()), 1e-12))).astype(np.uint64)
    code = np.zeros(len(pts), np.uint64)
    for b in range(bits):
        for a in range(3):
            code |= ((q[:, a] >> np.uint64(b)) & np.uint64(1)) << np.uint64(3 * b + a)
    return np.argsort(code, kind="stable")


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
