"""Per-frame passes of the video composite: the place to add work done on every frame.

A pass is a `FramePass` object; the frame loop (`composite.run.composite_frames`) calls, in the order of
the list `composite.pass_list.frame_passes` returns:

* `early(objects, occluder, own_renderer)` once, first, while the run's renderer is still being made (a
  pass may start there, in a thread of its own, what needs only the inputs);
* `start(run)` once before the first frame, with the run's `PassRun` (options, camera, frame size, the
  placed objects, the occluder mesh, and `setup.occ`, the `render.composite.OcclusionRenderer` that
  draws the objects and the occluder: a pass may add to what it draws);
* `before(frame)` for every decoded frame, before the objects are rendered and blended: the pass may
  replace `frame.rgb` (the plate the objects are blended over: e.g. a shadow darkening the real floor)
  or change what the renderer draws at this pose (e.g. a moving real object as one more occluder);
* `render(frame)` right after the objects' renders of the frame (`frame.rendered`, before they are
  blended), in the thread that owns the renderer: a pass's own renders of this pose go here;
* `after(frame)` once the frame is composited: `frame.out` (H, W, 3) uint8, `frame.mask` (H, W) uint8 or
  None (nothing drawn), `frame.plain` (the frame without occlusion, for --compare) may be changed;
* `finish()` after the last frame; its dict goes to the run's stats under "passes" / the pass's `name`;
* `outputs()` a context manager entered with the run's outputs (a pass's own files: kept only when the
  whole video is done, removed when the run fails).

Frames without a pose (`frame.cam_from_world` None) reach `before`, `render` and `after` too; they are
passed through unchanged unless a pass changes them. `before` and `render` run on the main thread, which
owns the renderer (the GL context), between the reader thread (decode, tracking) and the writer thread
(encode, masks). `after` runs there too, after the frame's edge snapping and blending, unless the pass is
`pipelined` and so are all the passes after it in the list: their `after` hooks then run, in frame order,
on the finisher thread (`render.threads.InOrder`), with the edge snapping and blending when every pass is
pipelined, while the main thread renders the next frames. A pipelined pass does not render in `after` (its
renders go to `render`) and keeps what `after` needs of a frame apart from the next frames' (their `before`
and `render` may already have run; while a pass is not `ready`, the next frames' `before` and renders may
even run before this frame's `render`: the compositor's render of this frame is `frame.rendered`).

To add one: write a `FramePass` subclass (in its own module of this package, importing this one), and
append it in `composite.pass_list.frame_passes` when its option is set (an option of `CompositeConfig`, recorded with the others, so a run
with the pass is never taken for one without it). With no pass, the loop is exactly the plain composite.
The --preview image (`composite.preview`) and the RGB-D path (`composite.rgbd`) do not run passes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..render.virtual import VirtualObject
from .config import CompositeConfig
from .frames import FrameSetup


@dataclass
class PassRun:
    """What a pass sees of the whole run: the options, the video camera K (3, 3) (COLMAP pixel convention)
    with its distortion `dist` (k1, k2, p1, p2, or None), the frame size, the placed objects, the occluder
    (trimesh of the scene, world frame; None without occlusion) and the per-run render setup."""

    cfg: CompositeConfig
    K: np.ndarray
    dist: np.ndarray | None
    width: int
    height: int
    objects: list[VirtualObject]
    occluder: object | None
    setup: FrameSetup


@dataclass
class FrameState:
    """One frame as it goes through the loop: index `i`, time `t` (s), the plate `rgb` (H, W, 3) uint8,
    `cam_from_world` (4, 4) or None (no pose); the renders `rendered`; after compositing `out`, `mask` and `plain`."""

    i: int
    t: float
    rgb: np.ndarray
    cam_from_world: np.ndarray | None
    out: np.ndarray | None = None
    mask: np.ndarray | None = None
    plain: np.ndarray | None = None
    rendered: object | None = None
    """The objects' renders of this frame (`composite.frames.Rendered`; None without a pose), from `render` on."""


class FramePass:
    """A per-frame pass (see the module docstring); every hook does nothing unless overridden."""

    name = "pass"
    pipelined = False
    """True: `after` may run on the finisher thread (module docstring): it draws nothing and reads no state
    that a later frame's `before` or `render` changes."""

    def early(self, objects: list[VirtualObject], occluder, own_renderer: bool) -> None:
        """Once, first, before the run's renderer is made: the placed objects, the occluder (trimesh of the
        scene, or None) and whether the run makes its renderer itself (else a caller's is used). A pass may
        start, in a thread of its own, work that needs only these (its `start` then takes it)."""

    def start(self, run: PassRun) -> None:
        """Once, before the first frame."""

    def before(self, frame: FrameState) -> None:
        """Every frame, before the objects are rendered and blended over `frame.rgb`."""

    def ready(self) -> bool:
        """False while the pass is still making, in a thread of its own, what its `render` needs: the frame
        loop may then hold a few rendered frames instead of waiting (every pass pipelined)."""
        return True

    def render(self, frame: FrameState) -> None:
        """Every frame, after the objects' renders (`frame.rendered`), in the thread that owns the renderer."""

    def after(self, frame: FrameState) -> None:
        """Every frame, after compositing (`frame.out`, `frame.mask`, `frame.plain` are set)."""

    def finish(self) -> dict:
        """After the last frame: the pass's stats (JSON-able)."""
        return {}

    def outputs(self):
        """The pass's own outputs, a context manager entered with the run's (default: none)."""
        import contextlib

        return contextlib.nullcontext()
