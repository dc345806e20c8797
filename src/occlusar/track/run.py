"""The track stage: a pose for every frame of a video against a workspace's reconstruction."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..console import progress
from ..errors import InputError, OcclusarError, StageFailed
from ..video_io import FrameSource
from ..workspace import Workspace
from .map import TrackingMap, load_tracking_map
from .tracker import FramePose, Tracker, TrackerConfig

log = logging.getLogger(__name__)


@dataclass
class TrackConfig:
    """Options of `occlusar track`."""

    intrinsics: str | None = None
    """fx,fy,cx,cy[,k1,k2,p1,p2] of the video frames (pixels, COLMAP convention: top-left pixel centre 0.5);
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
    """

    times: np.ndarray
    poses: list[FramePose]
    fps: float
    track_s: float
    K: np.ndarray  # (3, 3) frame intrinsics used (COLMAP convention)

    def count(self, status: str) -> int:
        return sum(p.status == status for p in self.poses)

    @property
    def world_from_cam(self) -> list[np.ndarray | None]:
        return [p.world_from_cam for p in self.poses]

    def stats(self) -> dict:
        ok = [p for p in self.poses if p.cam_from_world is not None]
        return {"frames": len(self.poses), "tracked": self.count("tracked"), "relocalised": self.count("relocalised"),
                "lost": self.count("lost"), "fps": round(self.fps, 2),
                "median_inliers": float(np.median([p.n_inliers for p in ok])) if ok else 0.0,
                "median_reproj_px": float(np.median([p.reproj_err for p in ok])) if ok else float("nan")}


def parse_intrinsics(text: str) -> tuple[np.ndarray, np.ndarray]:
    """'fx,fy,cx,cy[,k1,k2,p1,p2]' -> K (3, 3), dist (4,); InputError naming the problem otherwise."""
    try:
        vals = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
    except ValueError as e:
        raise InputError(f"--intrinsics {text!r}: not numbers ({e}); expected fx,fy,cx,cy[,k1,k2,p1,p2]") from e
    if len(vals) not in (4, 5, 6, 8) or not np.all(np.isfinite(vals)):
        raise InputError(f"--intrinsics {text!r}: expected 4 (fx,fy,cx,cy) or 8 (+k1,k2,p1,p2) finite numbers, "
                         f"got {len(vals)}")
    fx, fy, cx, cy = vals[:4]
    if fx <= 0 or fy <= 0:
        raise InputError(f"--intrinsics {text!r}: focal lengths must be positive")
    dist = np.zeros(4)
    dist[: len(vals) - 4] = vals[4:]
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), dist


def frame_intrinsics(tmap: TrackingMap, width: int, height: int, text: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """K (3, 3), dist (4,) for frames of this size: parsed `text`, else the map camera scaled to the frame."""
    if text:
        return parse_intrinsics(text)
    w0, h0 = (int(v) for v in tmap.camera_size)
    sx, sy = width / w0, height / h0
    if abs(sx - sy) > 0.02 * max(sx, sy):
        log.warning("video %dx%d has another aspect ratio than the photos (%dx%d); scaling each axis separately; "
                    "pass --intrinsics if the video was cropped", width, height, w0, h0)
    K = np.diag([sx, sy, 1.0]) @ tmap.camera_K  # COLMAP convention scales exactly
    return K, np.asarray(tmap.camera_dist, float).copy()


def run_tracking(ws: Workspace, source: FrameSource, cfg: TrackConfig | None = None,
                 on_frame: Callable[[int, float, np.ndarray, FramePose], None] | None = None,
                 tmap: TrackingMap | None = None) -> TrackingResult:
    """Track every frame of `source` against the workspace's map (built on first use).

    `on_frame(index, time_s, rgb, frame_pose)` is called per frame (e.g. by a compositor).
    Raises StageFailed when no frame could be localised (a video of another scene).
    """
    cfg = cfg or TrackConfig()
    tmap = tmap or load_tracking_map(ws)
    K, dist = frame_intrinsics(tmap, source.width, source.height, cfg.intrinsics)
    if cfg.estimate_focal and not cfg.intrinsics:
        K = _fit_focal(tmap, source, K, dist, cfg.focal_frames)
    tracker = Tracker(tmap, K, source.width, source.height, cfg.tracker, dist)
    times, poses = [], []
    t0, t_track = time.perf_counter(), 0.0
    bar = progress(total=source.count or None, desc="track", unit="frame")
    try:
        for i, t, rgb in _decoded(source):
            if rgb.shape[:2] != (source.height, source.width):
                raise InputError(f"frame {i} of {source.path} is {rgb.shape[1]}x{rgb.shape[0]}, the first frame "
                                 f"{source.width}x{source.height}; all frames must have one size")
            t1 = time.perf_counter()
            fp = tracker.process(rgb)
            t_track += time.perf_counter() - t1
            times.append(t)
            poses.append(fp)
            if on_frame is not None:
                on_frame(i, t, rgb, fp)
            bar.update(1)
            bar.set_postfix(fps=f"{len(poses) / (time.perf_counter() - t0):.1f}", state=fp.status[0])
    finally:
        bar.close()
    if not poses:
        raise InputError(f"video {source.path} has no frames")
    wall = time.perf_counter() - t0
    res = TrackingResult(np.array(times), poses, len(poses) / max(wall, 1e-9), t_track, K)
    if res.count("lost") == len(poses):
        raise StageFailed(f"no frame of {source.path} could be localised in the reconstruction "
                          f"({len(poses)} frames); is it a video of the reconstructed scene?")
    return res


def _decoded(source: FrameSource):
    """source.frames(), with a decoding failure mid-video turned into a one-line InputError."""
    it = iter(source.frames())
    i = 0
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except OcclusarError:
            raise
        except Exception as e:  # PyAV raises many types for a corrupt stream
            raise InputError(f"cannot decode frame {i} of {source.path}: {e.__class__.__name__}: {e}") from e
        i += 1
        yield item


def _fit_focal(tmap: TrackingMap, source: FrameSource, K: np.ndarray, dist: np.ndarray, n: int) -> np.ndarray:
    """K with the focal length fitted on `n` frames spread over the first 2 s of the video."""
    from .focal import estimate_focal

    span = max(1, min(source.count or 60, int(round(2 * (source.fps or 30)))))
    step = max(1, span // max(n, 1))
    frames = []
    for i, _, rgb in _decoded(source):
        if i >= span:
            break
        if i % step == 0:
            frames.append(rgb)
    K_fit, info = estimate_focal(tmap, frames, K, dist)
    log.info("video focal length: %.1f px (photos' camera scaled: %.1f px), %d frames used",
             K_fit[0, 0], K[0, 0], info["frames_used"])
    return K_fit
