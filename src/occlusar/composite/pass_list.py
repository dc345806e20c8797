"""The per-frame passes a video composite runs, in order (`frame_passes`); what a pass is: `composite.passes`.

This module imports the passes' modules, which import `composite.passes`: the list lives here, apart from
the base class, so that no two modules of the package import each other.
"""

from __future__ import annotations

from .inputs import CompositeInputs
from .light_pass import LightPass, resolve_light
from .moving import MovingPass, resolve_moving
from .passes import FramePass


def frame_passes(inputs: CompositeInputs) -> list[FramePass]:
    """The passes `inputs.cfg` asks for, in the order they run: moving occluders (when the scene mesh has
    an appearance to compare the frames with), then the light (shading and shadows, unless the headlight
    without shadows is asked for)."""
    passes: list[FramePass] = []
    cfg = inputs.cfg
    plate_mesh = resolve_moving(cfg, inputs.ws)
    if plate_mesh is not None:  # first: it sees the frame before any pass changes it
        passes.append(MovingPass(plate_mesh, cfg.moving_masks, inputs.ws.root / "composite"))
    light, source = resolve_light(cfg.light, cfg.light_dir, getattr(inputs.ws, "root", None))
    if light is not None or cfg.shadows:
        passes.append(LightPass(light, source, cfg.shadows))
    return passes
