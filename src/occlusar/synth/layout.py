"""Another layout of the generator's scene: its real objects moved and turned, and another video sweep.

By default (`layout` < 0) the scene's six real objects stand where `scene.build_scene` puts them and the
video follows `scene.video_path`'s one sweep, whatever the seed: seeds then differ only in their textures
(and the photos' small jitter), so scenes of several seeds share one geometry and one camera path. With a
layout number N >= 0, a generator of its own (N plus `LAYOUT_SEED_OFFSET`; the scene's textures, drawn
from the seed's, stay the same) moves each real object on the floor by up to `SHIFT_M` and turns it about
the vertical by up to `TURN_DEG`, and draws the sweep's radius, height, arc and direction.

The floor, the wall and the virtual objects stay where they are (the movers' walking lines are laid out
against the virtual objects: `synth.movers`); the limits keep the real objects apart and the sweep's camera
clear of the movers' lines.
"""

from __future__ import annotations

import numpy as np

LAYOUT_SEED_OFFSET = 15485863
"""The layout's generator is seeded with the layout number plus this (own stream)."""
SHIFT_M = 0.12
"""Largest move of a real object along each floor axis (metres)."""
TURN_DEG = 30.0
"""Largest turn of a real object about the vertical through its base centre (degrees)."""
FIXED = ("floor", "wall")


def object_moves(layout: int, names: list[str]) -> dict[str, np.ndarray]:
    """(4, 4) world transforms (a turn about the vertical through the object's base centre, then a move
    on the floor) per real object name, drawn in the order of `names`; {} for `layout` < 0."""
    if layout < 0:
        return {}
    rng = np.random.default_rng(layout + LAYOUT_SEED_OFFSET)
    out = {}
    for name in names:
        if name in FIXED:
            continue
        dx, dy = rng.uniform(-SHIFT_M, SHIFT_M, 2)
        a = np.radians(rng.uniform(-TURN_DEG, TURN_DEG))
        T = np.eye(4)
        T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
        T[:2, 3] = dx, dy
        out[name] = T
    return out


def place_objects(meshes: list, layout: int) -> list:
    """`meshes` (`scene.SceneMesh` list) with each real object's mesh turned and moved (`object_moves`),
    in place; the floor, wall and anything not an object unchanged. Returns `meshes`."""
    moves = object_moves(layout, [m.name for m in meshes])
    for m in meshes:
        T = moves.get(m.name)
        if T is None:
            continue
        c = np.asarray(m.mesh.vertices).mean(0)
        C = np.eye(4)
        C[:2, 3] = c[:2]
        Ci = np.eye(4)
        Ci[:2, 3] = -c[:2]
        m.mesh.apply_transform(C @ T @ Ci)  # turned about its own vertical axis, then moved
    return meshes


def sweep(layout: int, video_path):
    """The video path for `layout`: `video_path` (a function n -> poses, `scene.video_path`) itself for
    `layout` < 0, else n -> `video_path(n, radius, height, arc_deg)` with those drawn (radius 2.25-2.7 m,
    camera height 1.0-1.35 m, arc 55-80 degrees), run backwards half the time."""
    if layout < 0:
        return video_path
    rng = np.random.default_rng(layout + LAYOUT_SEED_OFFSET + 1)
    radius, height, arc = rng.uniform(2.25, 2.7), rng.uniform(1.0, 1.35), rng.uniform(55.0, 80.0)
    backwards = bool(rng.random() < 0.5)

    def path(n: int) -> list[np.ndarray]:
        poses = video_path(n, radius=float(radius), height=float(height), arc_deg=float(arc))
        return poses[::-1] if backwards else poses

    return path
