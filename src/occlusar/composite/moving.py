"""The composite's moving-occluder pass: things the photos never saw hide the virtual objects they pass.

`MovingPass` runs `moving.frame_pass.MovingOccluders` on every posed frame (the raw frame, before any other
pass changed it) and shows the frame instead of the composite where a thing is nearer than the virtual
surface; with --moving-masks it writes the matte of what it found, one PNG per frame (0 where nothing).
`appearance_mesh_path` says which mesh gives the background plate and checks, before any work, that it has
an appearance to compare with (`check_appearance`).
"""

from __future__ import annotations

import contextlib
import logging
import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..moving.frame_pass import FrameMoving, FramePlates, MovingOccluders, apply_hide
from ..moving.plate import (
    _obj_textures,
    check_appearance_files,
    has_appearance,
    load_appearance_mesh,
    plate_mesh,
)
from ..video_io import PngFolder
from .passes import FramePass, FrameState, PassRun

log = logging.getLogger(__name__)

MODES = ("auto", "on", "off")
"""--moving: auto (on where the scene has an appearance; a mesh with none: a warning, off), on (an error
instead), off."""


def appearance_mesh_path(ws, mesh: Path | None) -> Path | None:
    """The mesh of the background plate: `mesh` (--mesh), else the workspace's textured mesh, else its
    vertex-coloured mesh/scene.ply; None when there is none."""
    if mesh is not None:
        return Path(mesh)
    for p in (ws.scene_textured_obj, ws.scene_ply):
        if p.is_file():
            return p
    return None


def _ply_has_colours(path: Path) -> bool:
    with open(path, "rb") as f:
        head = f.read(4096).split(b"end_header")[0].decode("ascii", "replace")
    return all(f"property uchar {c}" in head or f"property float {c}" in head for c in ("red", "green", "blue"))


def _obj_has_colours(path: Path) -> bool:
    with open(path, "rb") as f:
        for line in f.read(1 << 20).decode("utf-8", "replace").splitlines():
            if line.startswith("v "):
                return len(line.split()) >= 7  # x y z r g b
    return False


def check_appearance(path: Path) -> bool:
    """Whether `path` can give a background plate, from its files alone (no full load): an OBJ whose
    materials name existing textures (InputError naming a missing one), or an OBJ or PLY with vertex
    colours; another format is loaded to see."""

    suffix = path.suffix.lower()
    if suffix == ".obj":
        check_appearance_files(path)
        return bool(_obj_textures(path)) or _obj_has_colours(path)
    if suffix == ".ply":
        return _ply_has_colours(path)
    try:
        return has_appearance(load_appearance_mesh(path))
    except InputError:
        return False


def resolve_moving(cfg, ws) -> Path | None:
    """The plate mesh of a composite with `cfg.moving` (None: the pass is off); InputError for a bad --moving,
    a missing texture, or (with --moving on) a mesh without appearance. Runs before any work."""
    if cfg.moving not in MODES:
        raise InputError(f"unknown --moving {cfg.moving!r}: choose {', '.join(MODES)}")
    if cfg.moving == "off" or not cfg.occlusion:
        if cfg.moving_masks is not None:
            raise InputError("--moving-masks needs --moving auto or on (and occlusion)")
        return None
    path = appearance_mesh_path(ws, cfg.mesh)
    if path is not None and not path.is_file():
        raise InputError(f"scene mesh {path} does not exist")
    if path is not None and check_appearance(path):
        return path
    what = f"scene mesh {path} has no appearance (no texture, no vertex colours)" if path else "no scene mesh"
    if cfg.moving == "on" or cfg.moving_masks is not None:
        raise InputError(
            f"{what}: moving occluders compare the video with it; give a textured or coloured mesh, or --moving off"
        )
    log.warning("%s: moving occluders are off (things not in the reconstruction will not hide the objects)", what)
    return None


class MovingPass(FramePass):
    """The pass (module docstring); its stats: frames in which something moved in front of a virtual object,
    the virtual pixels it hid, frames with anything found, the pass's seconds.

    Pipelined (`composite.passes`) without lens distortion: the plates are drawn in `render` (the GL
    thread), the comparison, contact, matte and hiding run in `after` (the finisher thread, in frame order).
    With a lens the objects' depth may be drawn in `after`, so the pass keeps `after` on the GL thread."""

    name = "moving"
    pipelined = True

    def __init__(self, mesh_path: Path, masks_dir: Path | None = None, cache_dir: Path | None = None):
        self.mesh_path = Path(mesh_path)
        self.masks_dir = masks_dir
        self.cache_dir = cache_dir
        self.mov: MovingOccluders | None = None
        self.masks = None
        self._raw: dict[int, np.ndarray] = {}  # frame index -> the frame as decoded (`before`)
        self._plates: dict[int, FramePlates] = {}  # frame index -> its plates (`render`), for `after`
        self.counts = {
            "frames_in_front": 0,
            "hidden_virtual_px": 0,
            "frames_with_movers": 0,
            "foreground_px": 0,
            "region_px": 0,
            "seconds": 0.0,
            "after_seconds": 0.0,
        }

    def start(self, run: PassRun) -> None:
        t0 = time.perf_counter()
        mesh = plate_mesh(run.occluder, self.mesh_path, self.cache_dir)
        occ = run.setup.occ
        self.mov = MovingOccluders(occ.renderer, mesh, occ, (run.width, run.height), run.setup.warp)
        self.size = (run.height, run.width)
        self.pipelined = run.setup.warp is None  # with a lens, `find` may draw (the objects' depth)
        log.debug("moving occluders: background plate from %s (%d faces)", self.mesh_path, len(mesh.faces))
        self.counts["setup_s"] = round(time.perf_counter() - t0, 3)

    def outputs(self):
        """The mattes folder, renamed into place when the whole video is done (removed if it fails)."""
        if self.masks_dir is None:
            return contextlib.nullcontext()

        self.masks = PngFolder(self.masks_dir, fast=True)
        return self.masks

    def before(self, frame: FrameState) -> None:
        self._raw[frame.i] = frame.rgb  # the frame as decoded, whatever later steps draw into frame.rgb

    def render(self, frame: FrameState) -> None:
        if frame.cam_from_world is None or self.mov is None:
            return
        t0 = time.perf_counter()
        latest = getattr(frame.rendered, "latest", None)
        self._plates[frame.i] = self.mov.render_plates(frame.cam_from_world, latest)
        self.counts["seconds"] += time.perf_counter() - t0

    def after(self, frame: FrameState) -> None:
        raw = self._raw.pop(frame.i, frame.rgb)
        plates = self._plates.pop(frame.i, None)
        found = None
        if plates is not None:
            found = self.mov.find(raw, plates)
            self.counts["after_seconds"] += found.seconds
            self._count(frame, found, raw)
        if self.masks is not None:
            self.masks.write(found.matte if found is not None else np.zeros(self.size, np.uint8))

    def _count(self, frame: FrameState, found: FrameMoving, raw: np.ndarray) -> None:
        c = self.counts
        c["seconds"] += found.seconds
        c["region_px"] += found.region_px
        c["foreground_px"] += found.foreground_px
        c["frames_with_movers"] += found.foreground_px > 0
        if frame.out is None or found.hide_box is None:
            return
        if frame.out is frame.rgb or frame.out is raw:  # nothing drawn: the frame passes through
            return
        hidden, frame.mask = apply_hide(frame.out, raw, frame.mask, found.hide, found.hide_box)
        c["hidden_virtual_px"] += hidden
        c["frames_in_front"] += hidden > 0

    def finish(self) -> dict:
        out = dict(self.counts)
        if self.mov is not None:
            out["plate_uploads"] = self.mov.plate.rebuilds  # face subsets uploaded (`PlateRenderer.prepare`)
            self.mov.close()
        out["seconds"] = round(out["seconds"], 3)  # the GL thread's (`render`) and the finisher's (`after`)
        out["after_seconds"] = round(out["after_seconds"], 3)
        out["plate_mesh"] = str(self.mesh_path)
        if self.masks_dir is not None:
            out["masks"] = str(self.masks_dir)
        return out
