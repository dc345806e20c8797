"""Posing the video a workspace was reconstructed from: keyframes from the model, the frames between tracked.

A video workspace (`occlusar reconstruct VIDEO`) records which frames became its photos (keyframes.json,
sfm/video_frames.py). For that same video the keyframes' poses are the reconstruction's own, and the
frames between are tracked from the last keyframe (`Tracker.anchor`: the keyframe's 2D-3D observations
become the KLT tracks), with the reconstruction's camera scaled to the frames: the same camera, so no
focal fit, and no relocalisation as long as tracking holds. Frames before the first registered keyframe
are tracked backwards from it.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np

from ..camera import opencv_from_colmap_px
from ..workspace import Workspace, fingerprint_files
from .map import TrackingMap
from .tracker import FramePose, Tracker

log = logging.getLogger(__name__)


def keyframe_record(ws: Workspace) -> dict | None:
    """The workspace's keyframes.json (frame index and time of each keyframe), None for a photo workspace."""
    if ws.source.get("kind") != "video" or not ws.keyframes_path.is_file():
        return None
    try:
        record = json.loads(ws.keyframes_path.read_text())
        keyframes = record.get("keyframes", [])
        if not isinstance(keyframes, list) or not all(
            isinstance(kf, dict) and isinstance(kf.get("name"), str) and _frame_index(kf.get("frame")) is not None
            for kf in keyframes
        ):
            raise ValueError("keyframes must be a list of {name, frame}")
        return record
    except (OSError, ValueError, AttributeError):
        log.warning("unreadable %s: the video is tracked as any other", ws.keyframes_path)
        return None


def _frame_index(v) -> int | None:
    """A keyframe's frame index: a non-negative integer (JSON may hold it as a whole float), else None."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    if isinstance(v, float) and not math.isfinite(v):  # an int may be beyond any float or int64 (np.isfinite)
        return None
    if v < 0 or v != int(v):
        return None
    return int(v)


def is_source_video(ws: Workspace, video: Path) -> bool:
    """Whether `video` is the video file this workspace was reconstructed from (same name, size and time)."""
    video = Path(video)
    return (
        ws.source.get("kind") == "video"
        and video.is_file()
        and ws.source.get("fingerprint") == fingerprint_files([video])
    )


def keyframe_anchors(tmap: TrackingMap, record: dict) -> dict[int, int]:
    """{frame index: row of the map's images} of the keyframes the reconstruction registered."""
    row = {str(n): k for k, n in enumerate(tmap.image_names)}
    return {int(kf["frame"]): row[kf["name"]] for kf in record.get("keyframes", ()) if kf["name"] in row}


def anchor_observations(tmap: TrackingMap, image_row: int, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The map observations of image `image_row`: xy (M, 2) OpenCV pixels of a frame of `size` (w, h) (the
    keyframe's working copy may be downscaled), point rows (M,)."""
    sel = tmap.obs_image == image_row
    s = size[0] / float(tmap.image_size[image_row][0])
    xy = opencv_from_colmap_px(tmap.obs_xy[sel].astype(np.float64) * s)  # COLMAP pixels scale about the corner
    return xy.astype(np.float32), tmap.obs_point[sel].astype(np.int64)


class KeyframedTracking:
    """`process(i, rgb) -> FramePose` for frames i = 0, 1, ... of the workspace's own video, in order.

    tracker : a Tracker with the reconstruction's camera scaled to the frames; anchors : `keyframe_anchors`;
    early : the frames (index, rgb) before the first anchor, tracked backwards at construction.
    """

    def __init__(self, tmap: TrackingMap, tracker: Tracker, anchors: dict[int, int], early: list | None = None):
        self.map, self.tracker, self.anchors = tmap, tracker, dict(anchors)
        self.size = (tracker.width, tracker.height)
        self.first = min(self.anchors) if self.anchors else None
        self._early: dict[int, FramePose] = {}
        if early and self.first is not None:
            self._track_backwards(early)

    def _anchor(self, i: int, rgb: np.ndarray) -> FramePose:
        k = self.anchors[i]
        xy, pid = anchor_observations(self.map, k, self.size)
        return self.tracker.anchor(rgb, self.map.image_cam_from_world[k], xy, pid)

    def _track_backwards(self, early: list) -> None:
        """Poses of the frames before the first anchor: from it backwards (then the motion state is reset)."""
        frames = {i: rgb for i, rgb in early if i <= self.first}
        if self.first not in frames:
            return
        self._anchor(self.first, frames[self.first])
        for i in range(self.first - 1, -1, -1):
            if i in frames:
                self._early[i] = self.tracker.process(frames[i])
        self.tracker.reset()

    def process(self, i: int, rgb: np.ndarray) -> FramePose:
        if i in self.anchors:
            return self._anchor(i, rgb)
        if i in self._early:
            return self._early[i]
        return self.tracker.process(rgb)


def keyframed_tracking(ws: Workspace, tmap: TrackingMap, tracker: Tracker, source) -> KeyframedTracking | None:
    """The keyframe-anchored tracking of `source` (a video_io.FrameSource) when it is the workspace's own
    video with registered keyframes, else None (track it as any other video)."""
    record = keyframe_record(ws)
    if record is None or not is_source_video(ws, source.path):
        return None
    anchors = keyframe_anchors(tmap, record)
    if not anchors:
        log.warning("none of the keyframes of %s is in the reconstruction: tracking it as any other video", source.path)
        return None
    first, early = min(anchors), []
    if first > 0:
        for i, _, rgb in source.frames():
            early.append((i, rgb))
            if i >= first:
                break
    log.info(
        "%s is this workspace's video: %d keyframes posed by the reconstruction, the frames between tracked",
        source.path.name,
        len(anchors),
    )
    return KeyframedTracking(tmap, tracker, anchors, early)
