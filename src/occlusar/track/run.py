"""The track stage: a pose for every frame of a video against a workspace's reconstruction."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..console import progress
from ..errors import InputError, StageFailed
from ..poses_io import write_tum
from ..video_io import FrameSource, decoded_frames, remove_leftovers
from ..view.raycast import MeshCaster
from ..workspace import Workspace, config_dict, fingerprint_files
from .focal import estimate_focal
from .keyframed import is_source_video, keyframed_tracking
from .map import TrackingMap, load_tracking_map
from .states import summarise, summary_line, write_states
from .tracker import FramePose, Tracker, TrackerConfig

log = logging.getLogger(__name__)


@dataclass
class TrackConfig:
    """Options of `occlusar track`."""

    intrinsics: Camera | None = None
    """The video frames' camera (`camera.parse_intrinsics`), scaled to the frames when its size is known;
    default: the reconstruction's camera scaled to the frame size."""
    estimate_focal: bool = False
    """Fit the focal length on a few early frames (a video from another camera or zoom than the photos)."""
    focal_frames: int = 6
    """Frames used for the focal fit, spread over the first 2 seconds."""
    tracker: TrackerConfig = field(default_factory=TrackerConfig)


@dataclass(frozen=True)
class TrackingResult:
    """Per-frame results of a tracking run.

    times : (N,) s; poses : N FramePose (cam_from_world or None); fps : frames per second of decode + tracking
    seconds : time of the tracker's steps (klt, pnp, sift, lift); lifted / promoted : points lifted onto the
    mesh, and those confirmed and used for PnP (0 without lifting)
    """

    times: np.ndarray
    poses: list[FramePose]
    fps: float
    track_s: float
    camera: Camera  # the frames' intrinsics used
    seconds: dict = field(default_factory=dict)
    lifted: int = 0
    promoted: int = 0
    lifting: bool = False

    @property
    def states(self) -> list[str]:
        return [p.state for p in self.poses]

    def count(self, status: str) -> int:
        return sum(p.status == status for p in self.poses)

    @property
    def world_from_cam(self) -> list[np.ndarray | None]:
        return [p.world_from_cam for p in self.poses]

    def stats(self) -> dict:
        ok = [p for p in self.poses if p.cam_from_world is not None]
        measured = [p for p in ok if p.n_inliers > 0]
        return {
            "frames": len(self.poses),
            "tracked": self.count("tracked"),
            "relocalised": self.count("relocalised"),
            "keyframes": self.count("keyframe"),
            "predicted": self.count("predicted"),
            "lost": self.count("lost"),
            "fps": round(self.fps, 2),
            "median_inliers": float(np.median([p.n_inliers for p in measured])) if measured else 0.0,
            "median_reproj_px": float(np.median([p.reproj_err for p in measured])) if measured else float("nan"),
            "states": summarise(self.states),
            "lifting": self.lifting,
            "lifted_points": self.lifted,
            "lifted_points_used": self.promoted,
            "tracker_seconds": {k: round(v, 3) for k, v in self.seconds.items()},
        }


def frame_camera(tmap: TrackingMap, width: int, height: int, given: Camera | None = None) -> Camera:
    """The camera of frames of this size: `given` (scaled when its size is known), else the
    reconstruction's camera scaled to the frame (`Camera.scaled_to`'s aspect policy)."""
    if given is not None:
        return given.scaled_to(width, height, "--intrinsics")
    return tmap.camera.scaled_to(width, height, "the reconstruction's camera")


def scene_mesh_file(ws: Workspace) -> Path | None:
    """The workspace's scene mesh (mesh/scene.ply, else scene.obj; the map's frame), or None."""
    return next((p for p in (ws.scene_ply, ws.scene_obj) if p.is_file()), None)


def load_caster(path: Path):
    """A `view.raycast.MeshCaster` of the mesh file `path`, or None (with one log line) when it is empty or
    unreadable."""
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for a broken file; tracking goes on without lifting
        log.warning("cannot read the scene mesh %s (%s: %s): tracking without lifting", path, e.__class__.__name__, e)
        return None
    if len(getattr(mesh, "faces", ())) == 0:
        log.info("scene mesh %s is empty: tracking without lifting", path)
        return None
    return MeshCaster.from_trimesh(mesh)


def make_tracker(ws: Workspace | None, tmap: TrackingMap, camera: Camera, cfg: TrackerConfig, mesh=None) -> Tracker:
    """The tracker, with the scene mesh for lifting when `cfg.lift`: `mesh` (MeshCaster, trimesh, or a
    function returning one) or, when None, the workspace's (read when lifting is first needed)."""
    if cfg.lift and mesh is None and ws is not None:
        path = scene_mesh_file(ws)
        if path is None:
            log.info("no scene mesh in %s: tracking without lifting features onto it", ws.root)
        else:
            mesh = lambda: load_caster(path)  # noqa: E731 (read on first use)
    return Tracker(tmap, camera, cfg, mesh=mesh if cfg.lift else None)


def run_tracking(
    ws: Workspace, source: FrameSource, cfg: TrackConfig | None = None, tmap: TrackingMap | None = None, mesh=None
) -> TrackingResult:
    """Track every frame of `source` against the workspace's map (built on first use), lifting features
    onto `mesh` (default: the workspace's scene mesh) when `cfg.tracker.lift`.

    Raises StageFailed when no frame could be localised (a video of another scene).
    """
    cfg = cfg or TrackConfig()
    tmap = tmap or load_tracking_map(ws)
    camera = frame_camera(tmap, source.width, source.height, cfg.intrinsics)
    own_video = cfg.intrinsics is None and is_source_video(ws, source.path)  # the same camera: no focal fit
    if cfg.estimate_focal and cfg.intrinsics is None and not own_video:
        camera = fit_focal(tmap, source, camera, cfg.focal_frames)
    tracker = make_tracker(ws, tmap, camera, cfg.tracker, mesh)
    keyed = keyframed_tracking(ws, tmap, tracker, source) if own_video else None
    times, poses = [], []
    t0, t_track = time.perf_counter(), 0.0
    bar = progress(total=source.count or None, desc="track", unit="frame")
    try:
        for i, t, rgb in decoded_frames(source):
            if rgb.shape[:2] != (source.height, source.width):
                raise InputError(
                    f"frame {i} of {source.path} is {rgb.shape[1]}x{rgb.shape[0]}, the first frame "
                    f"{source.width}x{source.height}; all frames must have one size"
                )
            t1 = time.perf_counter()
            fp = tracker.process(rgb) if keyed is None else keyed.process(i, rgb)
            t_track += time.perf_counter() - t1
            times.append(t)
            poses.append(fp)
            bar.update(1)
            bar.set_postfix(fps=f"{len(poses) / (time.perf_counter() - t0):.1f}", state=fp.state[0])
    finally:
        bar.close()
    if not poses:
        raise InputError(f"video {source.path} has no frames")
    wall = time.perf_counter() - t0
    res = TrackingResult(
        np.array(times),
        poses,
        len(poses) / max(wall, 1e-9),
        t_track,
        camera,
        dict(tracker.seconds),
        tracker.n_lifted,
        tracker.n_promoted,
        tracker.lifting,
    )
    log.info("tracking states: %s", summary_line(res.states))
    if res.count("lost") == len(poses):
        hint = (
            ""
            if cfg.intrinsics is not None or cfg.estimate_focal
            else " (another camera or zoom: try --estimate-focal)"
        )
        raise StageFailed(
            f"0/{len(poses)} frames tracked: no frame of {source.path} could be localised in the "
            f"reconstruction; is it a video of the reconstructed scene?{hint}"
        )
    return res


STAGE = "tracking"


def run_track_video(
    ws: Workspace,
    source: FrameSource,
    cfg: TrackConfig,
    poses_path: Path,
    tmap: TrackingMap | None = None,
    states_path: Path | None = None,
) -> TrackingResult:
    """`occlusar track`: track `source`, write its poses (TUM) to `poses_path` (and the per-frame states,
    CSV, to `states_path`), and record a `tracking` stage.

    The record (config, the video's and the map's fingerprints, tracked counts, failure reason) is for
    provenance and the batch report; tracking always runs, since its output lives outside the workspace
    and costs about as much as decoding the video.
    """
    tmap = tmap or load_tracking_map(ws)
    files = sorted(source.path.iterdir()) if source.path.is_dir() else [source.path]
    config = {
        **config_dict(cfg),
        "video": str(source.path),
        "poses": str(poses_path),
        "states": None if states_path is None else str(states_path),
    }
    with ws.run_stage(STAGE, config, {"video": fingerprint_files(files)}, force=True, upstream=("tracking_map",)) as st:
        res = run_tracking(ws, source, cfg, tmap=tmap)
        write_poses(poses_path, res)
        if states_path is not None:
            remove_leftovers(states_path, "poses")  # a text file, as the poses
            write_states(states_path, res.poses)
        st.stats = res.stats()
    return res


def write_poses(path: Path, res: TrackingResult) -> None:
    """Write the tracked poses (TUM, world_from_cam, nan = lost) to `path`, first removing the temporaries of
    `path` that a killed run left beside it."""
    remove_leftovers(path, "poses")
    write_tum(path, res.times, res.world_from_cam)


def early_frames(source: FrameSource, n: int = 6) -> list:
    """`n` RGB frames (H, W, 3) uint8 spread over the first 2 s of the video (all of a short folder)."""
    span = max(1, min(source.count or 60, int(round(2 * (source.fps or 30)))))
    step = max(1, span // max(n, 1))
    frames = []
    for i, _, rgb in decoded_frames(source):
        if i >= span:
            break
        if i % step == 0:
            frames.append(rgb)
    return frames


def fit_focal(tmap: TrackingMap, source: FrameSource, camera: Camera, n: int = 6) -> Camera:
    """`camera` with the focal length fitted on `n` frames spread over the first 2 s of the video."""
    fitted, info = estimate_focal(tmap, early_frames(source, n), camera)
    log.info(
        "video focal length: %.1f px (photos' camera scaled: %.1f px), %d frames used",
        fitted.fx,
        camera.fx,
        info["frames_used"],
    )
    return fitted
