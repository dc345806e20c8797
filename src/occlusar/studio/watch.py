"""The video's frames for the studio's frame slider: frame i with its pose from the video's last composite.

The poses are those `composite --poses` wrote (world_from_cam per frame, scene frame); the camera is the
workspace's, scaled to the frames (what composite uses without --intrinsics or --estimate-focal).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..workspace import Workspace


class VideoFrames:
    """Frames of `video` (file or folder) and their poses; frames are decoded in order, so stepping forward
    costs one frame and stepping back decodes from the start again."""

    def __init__(self, ws: Workspace, video: Path, world_from_cam: list[np.ndarray]):
        from ..composite.inputs import workspace_camera
        from ..video_io import open_frames

        self.src = open_frames(Path(video))
        self.world_from_cam = world_from_cam
        self.camera = workspace_camera(ws, self.src)
        self.count = len(world_from_cam)
        self._it, self._last = None, None

    def frame(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8 frame i."""
        if not 0 <= i < self.count:
            raise InputError(f"frame {i} is outside the video's {self.count} posed frames")
        if self._last is None or self._last[0] > i:
            if self._it is not None:
                self._it.close()
            self._it, self._last = iter(self.src.frames()), None
        while self._last is None or self._last[0] < i:
            try:
                index, _, rgb = next(self._it)
            except StopIteration:
                raise InputError(f"the video has no frame {i}") from None
            self._last = (index, rgb)
        return self._last[1]

    def cam_from_world(self, i: int) -> np.ndarray:
        """(4, 4) cam_from_world of frame i; InputError when the frame was not posed."""
        T = self.world_from_cam[i]
        if not np.all(np.isfinite(T)):
            raise InputError(f"frame {i} has no pose (the tracker lost it)")
        return np.linalg.inv(T)
