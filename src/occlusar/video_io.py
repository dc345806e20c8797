"""Reading frames from a video file or a folder of images, and writing H.264 video atomically.

Frames are RGB uint8 arrays (H, W, 3). Times are in seconds from the first frame.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from .errors import InputError

VIDEO_SUFFIXES = {".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm"}
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


@dataclass
class FrameSource:
    """A sequence of frames: a video file (decoded with PyAV) or a folder of images sorted by name."""

    path: Path
    fps: float
    width: int
    height: int
    count: int  # number of frames (exact for folders; container's count for video, may be 0 if unknown)

    @property
    def is_folder(self) -> bool:
        return self.path.is_dir()

    def frames(self) -> Iterator[tuple[int, float, np.ndarray]]:
        """Yield (index, time_s, rgb (H, W, 3) uint8) for every frame."""
        if self.is_folder:
            import cv2

            for i, f in enumerate(_image_files(self.path)):
                bgr = cv2.imread(str(f), cv2.IMREAD_COLOR)
                if bgr is None:
                    raise InputError(f"cannot read frame {f}")
                yield i, i / self.fps, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            return
        import av

        with av.open(str(self.path)) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            t0 = None
            for i, frame in enumerate(container.decode(stream)):
                t = float(frame.time) if frame.time is not None else i / self.fps
                t0 = t if t0 is None else t0
                yield i, t - t0, frame.to_ndarray(format="rgb24")

    def frame_names(self) -> list[str]:
        """Per-frame names: file names for a folder, 000000.png... for a video."""
        if self.is_folder:
            return [f.name for f in _image_files(self.path)]
        return [f"{i:06d}.png" for i in range(self.count)]


def _natural_key(p: Path):
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]


def _image_files(folder: Path) -> list[Path]:
    return sorted((f for f in folder.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key)


def open_frames(path: str | Path, fps: float = 30.0) -> FrameSource:
    """Open a video file or a frame folder; one-line InputError when it is missing, unreadable or empty.

    `fps` is used for folders of frames (videos carry their own rate).
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"video {path} does not exist")
    if path.is_dir():
        files = _image_files(path)
        if not files:
            raise InputError(f"no frames (png/jpg) in folder {path}")
        import cv2

        first = cv2.imread(str(files[0]))
        if first is None:
            raise InputError(f"cannot read frame {files[0]}")
        return FrameSource(path, fps, first.shape[1], first.shape[0], len(files))
    import av

    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise InputError(f"{path} has no video stream")
            s = container.streams.video[0]
            rate = float(s.average_rate) if s.average_rate else fps
            width, height, count = s.codec_context.width, s.codec_context.height, s.frames
            if count == 0:  # container without a frame count: count by demuxing (no decode)
                count = sum(1 for p in container.demux(s) if p.size)
    except InputError:
        raise
    except Exception as e:  # PyAV raises many types for garbage input
        raise InputError(f"cannot read video {path}: {e.__class__.__name__}: {e}") from e
    if count == 0 or width == 0:
        raise InputError(f"video {path} has no frames")
    return FrameSource(path, rate, width, height, count)


class VideoWriter:
    """Writes RGB frames to an H.264 file under a temporary name; `close()` renames it into place.

    Use as a context manager: on an exception the partial file is removed and nothing appears at `path`.
    """

    def __init__(self, path: str | Path, fps: float, width: int, height: int, crf: int = 18,
                 preset: str = "veryfast"):
        import av
        from fractions import Fraction

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f".tmp-{self.path.stem}{self.path.suffix or '.mp4'}")
        try:
            self._c = av.open(str(self.tmp), mode="w")
        except Exception as e:
            raise InputError(f"cannot write {self.path}: {e}") from e
        rate = Fraction(fps).limit_denominator(1001)
        self._s = self._c.add_stream("libx264", rate=rate)
        self._s.width, self._s.height = width, height
        self._s.pix_fmt = "yuv420p"
        self._s.options = {"crf": str(crf), "preset": preset}  # libx264 speed/size trade-off
        self.frames_written = 0

    def write(self, rgb: np.ndarray) -> None:
        import av

        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        for packet in self._s.encode(frame):
            self._c.mux(packet)
        self.frames_written += 1

    def close(self) -> None:
        for packet in self._s.encode():
            self._c.mux(packet)
        self._c.close()
        self.tmp.replace(self.path)

    def abort(self) -> None:
        try:
            self._c.close()
        finally:
            self.tmp.unlink(missing_ok=True)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *_):
        if exc_type is None:
            self.close()
        else:
            self.abort()
