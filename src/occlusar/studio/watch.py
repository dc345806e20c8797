"""The studio's video: frame i with its pose from the video's last composite (the frame slider), and the
whole composite run as the real command in a child process (the composite button).

The poses are those `composite --poses` wrote (world_from_cam per frame, scene frame); the camera is the
workspace's, scaled to the frames (what composite uses without --intrinsics or --estimate-focal).
"""

from __future__ import annotations

import base64
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from ..composite.inputs import workspace_camera
from ..errors import InputError
from ..video_io import open_frames
from ..workspace import Workspace


class VideoFrames:
    """Frames of `video` (file or folder) and their poses; frames are decoded in order, so stepping forward
    costs one frame and stepping back decodes from the start again."""

    def __init__(self, ws: Workspace, video: Path, world_from_cam: list[np.ndarray]):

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


PROGRESS = re.compile(r"composite:.*?(\d+)/(\d+)")


def run_occlusar(argv: list[str], on_progress) -> tuple[int, str]:
    """Run `occlusar ARGV` in a child process (the real command, its own locks and atomic writes); calls
    on_progress(done, total) as its frame bar moves. Returns (exit code, its last line of output)."""
    env = {**os.environ, "OCCLUSAR_PROGRESS": "1", "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM", "egl")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "occlusar", *argv], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env
    )
    buf, last = b"", ""
    while chunk := proc.stdout.read1(4096):
        *lines, buf = re.split(rb"[\r\n]", buf + chunk)
        for raw in lines:
            line = raw.decode(errors="replace").strip()
            m = PROGRESS.search(line)
            if m:
                on_progress(int(m.group(1)), int(m.group(2)))
            elif line:
                last = line
    code = proc.wait()
    return code, buf.decode(errors="replace").strip() or last


def video_html(path: Path, max_bytes: int = 40_000_000) -> str | None:
    """An HTML <video> of the file, inline (the studio serves no files by URL); None when it is too large."""
    if not path.is_file() or path.stat().st_size > max_bytes:
        return None
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<video controls style="width:100%" src="data:video/mp4;base64,{data}"></video>'
