"""What an export writes out, gathered from a workspace: the tracked camera, the scene mesh, placed objects.

Frames: poses are `world_from_cam` in the scene frame (OpenCV camera axes) as `occlusar track` and
`composite --poses` write them (TUM, one line per video frame, nan = no pose); frame i of the pose file is
frame i of the video, numbered i + 1 in the exported animations (Blender's and Nuke's first frame is 1).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import InputError
from ..light.model import SceneLight
from ..poses_io import read_tum
from ..sfm.align import read_scene_frame
from ..workspace import Workspace

log = logging.getLogger(__name__)

TEXTURE_STAGE = "texture"
TEXTURED_MESH = "textured_mesh"
METRIC_FRAMES = ("marker", "gcp", "align-to")
"""Scene-frame sources (WS/scene_frame.json) whose unit is the metre; other frames are in SfM units."""


@dataclass(frozen=True)
class CameraTrack:
    """The video camera over every frame.

    times : (N,) s, from the pose file; world_from_cam : (N, 4, 4) scene frame, OpenCV axes, all-NaN where a
    frame has no pose; camera : the frames' intrinsics (COLMAP convention, size known); fps : frame rate.
    """

    times: np.ndarray
    world_from_cam: np.ndarray
    camera: Camera
    fps: float

    @property
    def tracked(self) -> np.ndarray:
        """(N,) bool: frames with a pose."""
        return np.all(np.isfinite(self.world_from_cam.reshape(len(self.times), -1)), axis=1)

    @property
    def frame_numbers(self) -> np.ndarray:
        """(N,) int, 1-based frame numbers of the exported animations."""
        return np.arange(1, len(self.times) + 1)

    @property
    def seconds(self) -> np.ndarray:
        """(N,) s from the first frame (glTF keyframe times)."""
        return self.times - self.times[0]


@dataclass(frozen=True)
class PlacedObject:
    """A virtual OBJ and its placement: world_from_object (4, 4), OBJ coordinates -> scene frame."""

    name: str
    path: Path
    world_from_object: np.ndarray


@dataclass(frozen=True)
class ExportScene:
    """Everything an export writes; `mesh` is None when none was asked for or found."""

    track: CameraTrack
    mesh: Path | None
    mesh_textured: bool
    video: Path | None
    objects: list[PlacedObject]
    metric: bool
    frame_source: str
    camera_from: str = "--intrinsics"
    """Where the frames' camera came from: --intrinsics, the poses file, or the workspace camera."""
    light: SceneLight | None = None
    """The scene's light (`--light`: the workspace's light.json, a file, or none)."""
    light_source: str = "none"


def read_track(poses: Path, camera: Camera, n_frames: int | None = None, fps: float | None = None) -> CameraTrack:
    """The poses of `poses` (TUM) with `camera`; `n_frames` (the video's count, when known) must not exceed
    the poses (extra poses are dropped with a warning, as composite does). The frame rate is `fps`, else
    the pose file's median time step, else 30."""
    times, wfc = read_tum(poses)
    if len(times) == 0:
        raise InputError(f"pose file {poses} has no poses")
    if n_frames:
        if len(times) < n_frames:
            raise InputError(f"{poses} has {len(times)} poses but the video has {n_frames} frames")
        if len(times) > n_frames:
            log.warning("%s has %d poses for %d frames; using the first %d", poses, len(times), n_frames, n_frames)
            times, wfc = times[:n_frames], wfc[:n_frames]
    track = CameraTrack(times, wfc, camera, 30.0)
    if not track.tracked.any():
        raise InputError(f"0/{len(times)} frames have a pose in {poses}: no camera to export")
    if fps is None:
        dt = np.diff(times)
        fps = 1.0 / float(np.median(dt)) if len(dt) and np.median(dt) > 0 else 30.0
    return CameraTrack(times, wfc, camera, float(fps))


def frames_camera(
    given: Camera | None, size: tuple[int, int] | None, workspace_camera, recorded: Camera | None = None
) -> Camera:
    """The frames' camera: `given` (--intrinsics), else `recorded` (the camera the poses file carries: the
    one composite used, a fitted focal included), each scaled to `size` when both sizes are known, else
    `workspace_camera()` (the reconstruction's camera scaled to the video). InputError when no image size
    is known."""
    if given is not None:
        if size is not None:
            return given.scaled_to(*size, "--intrinsics")
        if given.size is None:
            raise InputError("--intrinsics has no image size: give --video, or a JSON file with width and height")
        return given
    if recorded is not None:
        return recorded if size is None else recorded.scaled_to(*size, "the poses file's camera")
    if size is None:
        raise InputError(
            "give --video (the frames' size and the reconstruction's camera scaled to it) or "
            "--intrinsics with width and height"
        )
    return workspace_camera()


def scene_mesh(ws: Workspace, override: Path | None) -> tuple[Path, bool]:
    """(mesh file, textured?): `override`, else the texture stage's textured OBJ when it is done, else
    mesh/scene.obj (vertex colours), else mesh/scene.ply. InputError when there is none."""
    if override is not None:
        if not Path(override).is_file():
            raise InputError(f"scene mesh {override} does not exist")
        return Path(override), Path(override).suffix.lower() == ".obj" and _has_mtl(Path(override))
    rec = ws.stage(TEXTURE_STAGE)
    if rec is not None and rec.status == "done" and TEXTURED_MESH in rec.outputs:
        path = ws.output(TEXTURE_STAGE, TEXTURED_MESH)
        if Path(path).is_file():
            return Path(path), True
    for path in (ws.scene_obj, ws.scene_ply):
        if path.is_file():
            return path, False
    raise InputError(
        f"workspace {ws.root} has no scene mesh (mesh/scene.obj); run `occlusar reconstruct` first, or pass --mesh"
    )


def _has_mtl(path: Path) -> bool:
    with open(path, encoding="utf-8", errors="replace") as f:
        return any(line.startswith("mtllib") for line in f)


def frame_units(ws: Workspace) -> tuple[bool, str]:
    """(metric?, source) of the workspace's scene frame (sfm/align.py)."""

    frame = read_scene_frame(ws)
    return frame.source in METRIC_FRAMES, frame.source
