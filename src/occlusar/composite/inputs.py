"""What a composite reads, resolved once: the workspace (or a mesh alone), the placements, the frames, the
pose source and the video camera, with every existence check made before any work.

`resolve_target(cfg)` decides where the run is recorded and what is tracked against:

* `-w DIR`: that workspace (it must exist, unless a poses file and a mesh make it unnecessary);
* `--mesh M` and no workspace (none given, none under ./occlusar_ws/, or `--map-dir` given): the mesh
  alone, tracked against a map rendered from it, kept with the run's record in its map folder;
* neither: the one workspace under ./occlusar_ws/.

`resolve_inputs(cfg)` adds the rest for a video or a folder of frames (`CompositeInputs`): the decoded
frames' source, the placed objects, the occluder mesh's path, the poses file read and checked against the
video (or none), the --intrinsics camera. The tracker itself is built by `CompositeInputs.pose_source`,
inside the stage, so that a run skipped as unchanged never loads the map.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

from ..camera import Camera, camera_from_colmap
from ..errors import InputError
from ..render.placement import AtPixel
from ..render.virtual import Placement, VirtualObject, load_virtual
from ..sfm.colmap_adapter import read_model
from ..track.features import detect_sift_ahead
from ..track.keyframed import is_source_video
from ..track.tracker import TrackerConfig
from ..video_io import FrameSource, is_rgbd_folder, open_frames
from ..view.gl import prepare as prepare_renderer
from ..workspace import Workspace
from .config import DEFAULT_FPS, CompositeConfig
from .occluder import scene_mesh_path
from .placement import resolve_placements
from .poses import FilePoses, KeyframedPoses, MeshTrackedPoses, TrackedPoses

log = logging.getLogger(__name__)

WORKSPACES_DIR = "occlusar_ws"
"""The folder under the current one where `occlusar reconstruct` puts workspaces by default."""


@dataclass(frozen=True)
class Target:
    """Where the composite is recorded and what it tracks against: `ws` (a workspace, or the map folder
    of a mesh alone) and whether `mesh_alone` (cfg.mesh is tracked against: `ws` holds no reconstruction)."""

    ws: Workspace
    mesh_alone: bool
    placements: list[Placement]
    """One final placement per OBJ (cfg.placements with cfg.placement_requests resolved in `ws`)."""


def resolve_target(cfg: CompositeConfig, cwd: Path | None = None) -> Target:
    """The workspace (or mesh alone) of `cfg` and its placements; InputError before creating any folder
    when what is asked for cannot work (see the module docstring)."""
    cwd = Path.cwd() if cwd is None else Path(cwd)
    alone = cfg.workspace is None and cfg.mesh is not None and (cfg.map_dir is not None or not _has_workspace(cwd))
    if alone:  # the mesh alone: its map folder holds the map, the composite's record and the occluder cache
        from ..track.mesh_map import default_map_dir

        root = Path(cfg.map_dir) if cfg.map_dir is not None else default_map_dir(cfg.mesh)
        if not Path(cfg.mesh).is_file():
            raise InputError(f"mesh {cfg.mesh} does not exist")
        _check_mesh_alone_at(cfg)
    elif cfg.map_dir is not None:
        raise InputError("--map-dir is for --mesh without a workspace (-w)")
    else:
        root = (
            Path(cfg.workspace)
            if cfg.workspace is not None
            else (workspace_of_video(cwd / WORKSPACES_DIR, cfg.video) or only_workspace(cwd / WORKSPACES_DIR))
        )
        _check_workspace(root, cfg, is_rgbd_folder(cfg.video))
    ws = Workspace(root)
    placements = resolve_placements(ws, cfg.virtual, cfg.placements, cfg.placement_requests, cfg.mesh)
    return Target(ws, cfg.mesh is not None and not ws.sparse_dir.is_dir(), placements)


def workspace_of_video(root: Path, video: Path) -> Path | None:
    """The workspace under `root` reconstructed from `video` itself (`occlusar reconstruct VIDEO`), if any."""

    if not root.is_dir() or not Path(video).is_file():
        return None
    found = []
    for p in sorted(root.glob("*/")):
        try:
            if (p / "manifest.json").is_file() and is_source_video(Workspace(p), video):
                found.append(p)
        except InputError:  # an unreadable manifest: not this video's workspace
            continue
    return found[0] if len(found) == 1 else None


def only_workspace(root: Path) -> Path:
    """The one workspace (a folder with manifest.json) under `root`; InputError listing them otherwise."""
    found = sorted(p for p in root.glob("*/") if (p / "manifest.json").is_file()) if root.is_dir() else []
    if len(found) == 1:
        return found[0]
    if not found:
        raise InputError(f"no workspace under {root}: run `occlusar reconstruct PHOTOS/` first, or pass -w")
    raise InputError(
        f"{len(found)} workspaces under {root} ({', '.join(p.name for p in found)}): choose one "
        f"with -w {root.name}/NAME"
    )


def default_output(video: Path) -> Path:
    """VIDEO_occlusar.mp4 beside the video file (or beside the folder of frames)."""
    video = Path(video)
    stem = video.stem if video.is_file() else video.resolve().name
    return video.resolve().parent / f"{stem}_occlusar.mp4"


def _has_workspace(cwd: Path) -> bool:
    """Whether ./occlusar_ws/ holds a workspace (then --mesh without -w is its occluder, as before)."""
    root = cwd / WORKSPACES_DIR
    return root.is_dir() and any((p / "manifest.json").is_file() for p in root.glob("*/"))


def _check_mesh_alone_at(cfg: CompositeConfig) -> None:
    """--at PHOTO:u,v needs reconstructed photos, which a mesh alone does not have."""
    for r in cfg.placement_requests:
        if isinstance(r.at, AtPixel):
            raise InputError(
                f"--at {r.at}: placing on a photo pixel needs a reconstruction's photos; with --mesh "
                "alone give --at x,y,z (a point in the mesh's coordinates)"
            )


def _check_workspace(workspace: Path, cfg: CompositeConfig, rgbd: bool) -> None:
    """Fail before creating a workspace folder that would hold nothing."""
    if workspace.is_dir():
        return
    if rgbd:
        raise InputError(f"workspace {workspace} does not exist: run `occlusar fuse {cfg.video} -w {workspace}` first")
    if cfg.mesh is None and cfg.occlusion:
        raise InputError(
            f"workspace {workspace} does not exist, so it has no scene mesh: run `occlusar "
            "reconstruct` first, or pass --mesh"
        )
    if cfg.poses_in is None:
        raise InputError(
            f"workspace {workspace} does not exist, so there is no reconstruction to track "
            "against: run `occlusar reconstruct` first, or pass --poses-in"
        )


def load_objects(cfg: CompositeConfig, placements: list[Placement] | None = None) -> list[VirtualObject]:
    """The --virtual OBJs with their placements (`placements`, else cfg's); InputError when none or the
    counts differ."""
    if not cfg.virtual:
        raise InputError("no virtual object: give at least one --virtual OBJ")
    placements = (cfg.placements if placements is None else placements) or [Placement()] * len(cfg.virtual)
    if len(placements) != len(cfg.virtual):
        raise InputError(f"{len(placements)} placements for {len(cfg.virtual)} --virtual objects")
    return [load_virtual(p, pl) for p, pl in zip(cfg.virtual, placements)]


def video_camera(cfg: CompositeConfig, src: FrameSource) -> Camera | None:
    """The video camera from --intrinsics, scaled to the frames when its size is known; None if not given."""
    if cfg.intrinsics is None:
        return None
    return cfg.intrinsics.scaled_to(src.width, src.height, "--intrinsics")


def workspace_camera(ws: Workspace, src: FrameSource | None) -> Camera:
    """The reconstruction's first camera scaled to the frames (the video camera when none is given);
    without frames (`src` None), at the photos' size."""
    if not ws.sparse_dir.is_dir():
        raise InputError("no intrinsics for the video: pass --intrinsics (JSON with K, width, height; or fx,fy,cx,cy)")

    cam = next(iter(read_model(ws.sparse_dir).cameras.values()))
    camera = camera_from_colmap(cam.model, cam.params, cam.width, cam.height)
    if src is None:
        return camera
    log.info("video intrinsics: the photos' camera (%s) scaled to %dx%d", cam.model, src.width, src.height)
    return camera.scaled_to(src.width, src.height, f"the workspace camera ({ws.sparse_dir})")


def file_poses(cfg: CompositeConfig, src: FrameSource) -> FilePoses | None:
    """The --poses-in file read and checked against the video (before any work), or None."""
    if cfg.poses_in is None:
        return None
    if cfg.estimate_focal:
        raise InputError("--estimate-focal needs the tracker; it cannot be used with --poses-in")
    return FilePoses(cfg.poses_in, src.count)


@dataclass
class CompositeInputs:
    """Everything a video composite reads, checked: see the module docstring."""

    cfg: CompositeConfig
    target: Target
    src: FrameSource
    objects: list[VirtualObject]
    mesh_path: Path | None
    """The scene mesh drawn as the occluder (None without occlusion)."""
    from_file: FilePoses | None
    """The --poses-in poses, or None: the tracker."""
    given: Camera | None
    """The --intrinsics camera scaled to the frames, or None."""

    @property
    def ws(self) -> Workspace:
        return self.target.ws

    def pose_source(self):
        """(pose source, video Camera): the poses file of --poses-in, else the tracker (built here: it loads
        the map and may fit the focal length).

        The camera is --intrinsics' or, without it, the tracker's (the reconstruction's camera scaled, or
        its focal fitted; with a mesh alone, `MeshTrackedPoses`' intrinsics) or, with a poses file, the
        reconstruction's camera scaled.
        """
        cfg = self.cfg
        if self.from_file is not None:
            return self.from_file, self.given or workspace_camera(self.ws, self.src)
        if self.target.mesh_alone:
            poses = MeshTrackedPoses(self.ws, cfg.mesh, self.src, self.given, cfg.estimate_focal, cfg.tracker)
        else:  # the workspace's own video is posed from its keyframes, with its own camera
            poses = KeyframedPoses.of_own_video(self.ws, self.src, cfg.tracker) if self.given is None else None
            if poses is not None and cfg.estimate_focal:
                log.info(
                    "%s is the workspace's own video: its camera is the reconstruction's, no focal fit",
                    self.src.path.name,
                )
            poses = poses or TrackedPoses(self.ws, self.src, self.given, cfg.estimate_focal, cfg.tracker)
        return poses, poses.camera


def _first_frame_sift_ahead(cfg: CompositeConfig, ws: Workspace, src: FrameSource) -> None:
    """The tracker relocalises the video's first frame with SIFT against the map: that SIFT detected from
    here, in a thread of its own (`track.features.detect_sift_ahead`). Not for the workspace's own video,
    whose first frames are posed from its keyframes."""
    try:
        if cfg.intrinsics is None and is_source_video(ws, src.path):
            return
    except InputError:  # an unreadable manifest fails later, where the run reads it
        return
    tcfg = cfg.tracker or TrackerConfig()
    detect_sift_ahead(src.frames(), tcfg.sift_features, tcfg.sift_max_side)


def resolve_inputs(cfg: CompositeConfig, target: Target | None = None) -> CompositeInputs:
    """The inputs of a composite of a video or a folder of frames (not an RGB-D folder: `composite.rgbd`);
    InputError on the first one missing or unusable, before any output is touched."""
    target = target or resolve_target(cfg)
    src = open_frames(cfg.video, cfg.fps or DEFAULT_FPS)
    objects = load_objects(cfg, target.placements)
    if all(o.primitives is not None for o in objects):
        # the renderer made (GL initialised, its programs compiled) while the tracker loads; Mesa reads
        # LP_NUM_THREADS at the first context: the frame loop's setting (`composite.run`) first
        os.environ.setdefault("LP_NUM_THREADS", "0")
        from .light_pass import prepared_shadings  # the light's programs made there too

        ws_root = getattr(target.ws, "root", None)
        prepare_renderer(src.width, src.height, more=prepared_shadings(cfg.light, cfg.light_dir, ws_root, cfg.shadows))
    if cfg.poses_in is None and not target.mesh_alone:
        # after the renderer's start: the longer of the two, and the first frame waits for both
        _first_frame_sift_ahead(cfg, target.ws, src)
    mesh_path = scene_mesh_path(target.ws, cfg.mesh) if cfg.occlusion else None
    from_file = file_poses(cfg, src)  # bad input fails before anything is written
    if cfg.states is not None and from_file is not None:
        raise InputError("--states reports the tracker's states; it cannot be used with --poses-in")
    return CompositeInputs(cfg, target, src, objects, mesh_path, from_file, video_camera(cfg, src))
