"""Things the photos never saw: textured movers walking through the video, and a per-frame exposure drift.

A mover is a person-sized textured box or capsule standing on the floor (z = 0) and walking in a straight
line across the scene during part of the video, or (every fourth, from the third on) a textured door leaf
hinged on the floor in front of the objects, swinging open. Movers are drawn into the video only (never the photos, so
the reconstruction does not hold them) and enter the truth: the truth depth and masks see them as real
surfaces, so a mover nearer than a virtual object hides it.

Even-numbered movers walk between the video camera and the virtual objects (y near -1.15, nearer than
`object_front`, whose front lies at y = -0.88); odd-numbered ones walk behind `object_front` (y near -0.45,
in front of the cylinder and box_left), where a virtual object must be drawn over them. Each mover's size,
texture, direction, line and timing come from its own seeded generator, so the static scene (photos, scene,
video poses) is the same with and without movers.

The exposure drift multiplies each video frame's colours by a smooth per-channel gain (a global exposure
and a white-balance tilt), at most `amplitude` away from 1: what a phone's auto exposure does along a video.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import noise_texture, textured

MOVER_SEED_OFFSET = 7919
"""The movers' generator is seeded with the scene's seed plus this (own stream: the scene stays the same)."""
DRIFT_SEED_OFFSET = 104729
"""The exposure drift's generator: the scene's seed plus this."""


@dataclass(frozen=True)
class Mover:
    """One walking thing: its textured mesh (own frame: base centred at the origin, z up, metres) and its walk.

    It stands at `start` (x, y) on the floor at video time fraction `t0`, at `end` at `t1`, and is absent
    outside [t0, t1]; it faces its walking direction.
    """

    name: str
    mesh: object  # trimesh.Trimesh with TextureVisuals
    start: tuple[float, float]
    end: tuple[float, float]
    t0: float
    t1: float
    swing: tuple[float, float] | None = None
    """A door: it stands at `start` (its hinge; its leaf along its own +x) and turns about the vertical from
    yaw swing[0] to swing[1] (radians) between t0 and t1, instead of walking."""

    def world_from_mover(self, s: float) -> np.ndarray | None:
        """(4, 4) world_from_mover at video time fraction `s` in [0, 1]; None while the mover is absent."""
        if s < self.t0 or s > self.t1:
            return None
        u = (s - self.t0) / max(self.t1 - self.t0, 1e-9)
        a, b = np.asarray(self.start, float), np.asarray(self.end, float)
        xy = a + u * (b - a)
        d = b - a
        yaw = float(np.arctan2(d[1], d[0]))
        if self.swing is not None:
            xy = a
            yaw = self.swing[0] + (0.5 - 0.5 * np.cos(np.pi * u)) * (self.swing[1] - self.swing[0])  # eases in/out
        c, sn = np.cos(yaw), np.sin(yaw)
        T = np.eye(4)
        T[:2, :2] = [[c, -sn], [sn, c]]
        T[:2, 3] = xy
        return T


def build_movers(seed: int, n: int, texture_px: int = 256) -> list[Mover]:
    """`n` movers (see the module docstring), reproducible from the scene's `seed`."""
    import trimesh

    rng = np.random.default_rng(seed + MOVER_SEED_OFFSET)
    out = []
    for k in range(n):
        if k % 4 == 2:
            out.append(_door(rng, k, texture_px))
            continue
        height = float(rng.uniform(1.6, 1.85))
        width = float(rng.uniform(0.4, 0.5))  # along the walking direction (x) it is the body's depth
        depth = float(rng.uniform(0.24, 0.32))
        if k % 4 in (1, 2):  # a capsule: rounded outline
            r = depth / 2
            m = trimesh.creation.capsule(height=height - 2 * r, radius=r, count=[16, 16])
            m.apply_scale([width / depth, 1.0, 1.0])
            m.apply_translation([0, 0, height / 2])
        else:
            m = trimesh.creation.box((width, depth, height))
            m.apply_translation([0, 0, height / 2])
        tex = noise_texture(rng, texture_px, "rich", base=rng.uniform(40, 210, 3))
        in_front = k % 2 == 0
        y = float(rng.uniform(-1.25, -1.05) if in_front else rng.uniform(-0.5, -0.42))
        span = 1.5 if in_front else 0.75
        x0, x1 = (-span, span) if rng.random() < 0.5 else (span, -span)
        t0 = float(rng.uniform(0.0, 0.25))
        t1 = float(min(1.0, t0 + rng.uniform(0.6, 0.75)))
        out.append(Mover(f"mover_{k}", textured(m, tex), (x0, y), (x1, y + float(rng.uniform(-0.05, 0.05))), t0, t1))
    return out


def _door(rng, k: int, texture_px: int) -> Mover:
    """A door leaf (0.8-0.9 m by 2.0-2.1 m, 4 cm thick) hinged on the floor between the camera and the
    objects, swinging through a quarter turn and more during the middle of the video."""
    import trimesh

    width, height = float(rng.uniform(0.8, 0.9)), float(rng.uniform(2.0, 2.1))
    m = trimesh.creation.box((width, 0.04, height))
    m.apply_translation([width / 2, 0.0, height / 2])  # the hinge on the mover's own z axis
    tex = noise_texture(rng, texture_px, "rich", base=rng.uniform(40, 210, 3))
    side = -1.0 if rng.random() < 0.5 else 1.0
    hinge = (side * float(rng.uniform(0.9, 1.2)), float(rng.uniform(-1.25, -1.05)))
    # closed: the leaf lies along the walking line, away from the middle; it opens towards the camera and on
    # across the middle, in front of the objects
    closed = np.pi if side < 0 else 0.0
    opened = closed - side * float(rng.uniform(2.2, 2.6))
    t0 = float(rng.uniform(0.1, 0.25))
    t1 = float(min(1.0, t0 + rng.uniform(0.5, 0.65)))
    return Mover(f"mover_{k}", textured(m, tex), hinge, hinge, t0, t1, swing=(float(closed), float(opened)))


def mover_triangles(movers: list[Mover], s: float) -> tuple[np.ndarray, np.ndarray] | None:
    """World vertices (V, 3) float64 and faces (F, 3) int of the movers present at time fraction `s`."""
    verts, faces, base = [], [], 0
    for m in movers:
        T = m.world_from_mover(s)
        if T is None:
            continue
        v = np.asarray(m.mesh.vertices) @ T[:3, :3].T + T[:3, 3]
        verts.append(v)
        faces.append(np.asarray(m.mesh.faces) + base)
        base += len(v)
    if not verts:
        return None
    return np.concatenate(verts), np.concatenate(faces)


def exposure_gains(seed: int, n_frames: int, amplitude: float) -> np.ndarray:
    """(n_frames, 3) float64 per-channel colour gains: a smooth exposure and white-balance drift.

    Each channel's gain is 1 + amplitude * (0.7 g(t) + 0.3 w_c(t)) with g, w_c smooth sums of two random
    sinusoids in [-1, 1]: |gain - 1| <= amplitude, and the extremes are reached along the video.
    """
    if amplitude <= 0 or n_frames == 0:
        return np.ones((n_frames, 3))
    rng = np.random.default_rng(seed + DRIFT_SEED_OFFSET)
    t = np.linspace(0.0, 1.0, n_frames)

    def wave():
        f = rng.uniform(0.5, 2.0, 2)
        ph = rng.uniform(0, 2 * np.pi, 2)
        w = 0.6 * np.sin(2 * np.pi * f[0] * t + ph[0]) + 0.4 * np.sin(2 * np.pi * f[1] * t + ph[1])
        return w / max(np.abs(w).max(), 1e-9)  # reaches +-1 along the video

    g = wave()
    return np.stack([1.0 + amplitude * (0.7 * g + 0.3 * wave()) for _ in range(3)], axis=1)


def apply_gain(rgb: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """rgb (H, W, 3) uint8 times per-channel `gain` (3,), rounded and clipped to uint8."""
    return np.clip(np.rint(rgb.astype(np.float32) * np.asarray(gain, np.float32)), 0, 255).astype(np.uint8)
