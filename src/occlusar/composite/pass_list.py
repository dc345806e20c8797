"""The per-frame passes a video composite runs, in order (`frame_passes`); what a pass is: `composite.passes`.

This module imports the passes' modules, which import `composite.passes`: the list lives here, apart from
the base class, so that no two modules of the package import each other.
"""

from __future__ import annotations

from .inputs import CompositeInputs
from .light_pass import LightPass, resolve_light
from .passes import FramePass


def frame_passes(inputs: CompositeInputs) -> list[FramePass]:
    """The passes `inputs.cfg` asks for, in the order they run: the light (shading and shadows, unless the
    headlight without shadows is asked for)."""
    passes: list[FramePass] = []
    cfg = inputs.cfg
    light, source = resolve_light(cfg.light, cfg.light_dir, getattr(inputs.ws, "root", None))
    if light is not None or cfg.shadows:
        passes.append(LightPass(light, source, cfg.shadows))
    return passes
