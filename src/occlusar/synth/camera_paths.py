"""Video camera paths beyond the standard sweep: a close-up of a part of the scene the photos hardly cover.

The photos stand on an arc 3 m from the scene centre and look at it (`scene.photo_path`): the right end of the
back wall lies outside most of their views and at grazing angles in the rest, and at 3 m its texture is
seen coarsely. The close-up video starts on the standard sweep, turns and moves in to `distance` from that
wall, then slides along it: most of its view is then surface with few map points, at another scale.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..geometry import world_from_cam_looking_at
from .scene import WALL_Y, video_path

CLOSE_UP_TARGET = np.array([2.1, WALL_Y, 1.1])
"""Where the close-up looks at the start of its slide: the back wall, right of the objects."""


def _ease(u: np.ndarray | float) -> np.ndarray | float:
    u = np.clip(u, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * u)


def close_up_path(
    n: int,
    target=CLOSE_UP_TARGET,
    distance: float = 0.6,
    slide=(0.5, 0.0, 0.0),
    sweep_part: float = 0.3,
    approach_part: float = 0.3,
) -> list[np.ndarray]:
    """world_from_cam (4, 4) of `n` frames: the first `sweep_part` of the standard sweep, an approach over
    `approach_part` to `distance` m in front of `target` (on the back wall, looking at it square on), then a
    slide by `slide` (m) along the wall for the rest."""
    sweep = video_path(n)
    target = np.asarray(target, float)
    slide = np.asarray(slide, float)
    normal = np.array([0.0, -1.0, 0.0])  # the wall faces -y, towards the cameras
    k0 = max(1, int(round(sweep_part * n)))
    k1 = max(k0 + 1, int(round((sweep_part + approach_part) * n)))
    c_a = sweep[k0 - 1][:3, 3]
    look_a = c_a + 2.4 * sweep[k0 - 1][:3, 2]  # a point ahead on the sweep's optical axis
    c_b, look_b = target + distance * normal, target
    out = list(sweep[:k0])
    for i in range(k0, n):
        if i < k1:
            e = _ease((i - k0 + 1) / (k1 - k0))
            c, look = (1 - e) * c_a + e * c_b, (1 - e) * look_a + e * look_b
        else:
            e = _ease((i - k1 + 1) / max(n - k1, 1))
            c, look = c_b + e * slide, look_b + e * slide
        out.append(world_from_cam_looking_at(c, look))
    return out


PATHS = ("sweep", "close-up", "handheld")


def camera_path(kind: str, n: int, default, seed: int = 0, fps: float = 30.0) -> list[np.ndarray]:
    """world_from_cam of `n` frames of path `kind` ("sweep": `default(n)`, the generator's own; "close-up";
    "handheld": the sweep with a seeded hand shake, `synth.handheld`)."""
    if kind not in PATHS:
        raise InputError(f"unknown video path {kind!r}: choose {', '.join(PATHS)}")
    if kind == "handheld":
        from .handheld import handheld_path

        return handheld_path(n, seed, fps)
    return close_up_path(n) if kind == "close-up" else default(n)
