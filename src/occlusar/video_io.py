"""Frames in and out: a video file or a folder of images to read; H.264 files and PNG folders to write.

Frames are RGB uint8 arrays (H, W, 3). Times are in seconds from the first frame. Every writer works
under a temporary name (`occlusar.atomic`, carrying the writer's pid) renamed into place when complete;
`claim_output` refuses, before any work, an output path whose present content the command did not write,
and removes what a killed run of it left beside that path.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from .atomic import atomic_path, owner_alive, remove, tmp_sibling
from .errors import InputError, OcclusarError

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = {".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm"}
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}
_IMAGE_FORMATS = {"image2"}
"""FFmpeg demuxers of still images (with every `*_pipe` one: jpeg_pipe, png_pipe ...): such a file opens as a
one-frame "video". Animated formats (gif, apng) are videos."""
FRAME_FILE = re.compile(r"^\d{6}\.png$")
"""Names of the PNG frames and masks the writers here produce: 000000.png, 000001.png, ..."""


@dataclass
class FrameSource:
    """A sequence of frames: a video file (decoded with PyAV) or a folder of images sorted by name."""

    path: Path
    fps: float
    width: int
    height: int
    count: int  # number of frames (exact for folders; container's count for video, may be 0 if unknown)
    rotation: int = 0
    """Degrees counter-clockwise (0, 90, 180, 270) the container's display matrix turns the decoded frames
    (phones store portrait video as landscape plus this tag); frames, width and height are as displayed."""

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
            t0, i, skipped = None, 0, 0
            for frame in _decodable_frames(container, stream, self.path):
                if frame is None:
                    skipped += 1
                    continue
                t = float(frame.time) if frame.time is not None else i / self.fps
                t0 = t if t0 is None else t0
                yield i, t - t0, displayed(frame.to_ndarray(format="rgb24"), self.rotation)
                i += 1
            if skipped or (self.count and i < self.count):
                log.warning(
                    "video %s: %d of %d frames could not be decoded (corrupt or truncated file); "
                    "used the %d that decode",
                    self.path.name,
                    max(self.count - i, skipped),
                    max(self.count, i + skipped),
                    i,
                )

    def frame_names(self) -> list[str]:
        """Per-frame names: file names for a folder, 000000.png... for a video."""
        if self.is_folder:
            return [f.name for f in _image_files(self.path)]
        return [f"{i:06d}.png" for i in range(self.count)]


def _decodable_frames(container, stream, path: Path):
    """The stream's frames in order, None for each packet that fails to decode (corrupt data).

    Decoding packet by packet keeps the frames after a corrupt packet; a demuxer that fails (a file cut
    mid-packet) ends the stream there.
    """
    import av

    packets = container.demux(stream)
    while True:
        try:
            packet = next(packets)
        except StopIteration:
            return
        except av.error.FFmpegError as e:
            log.debug("video %s: demuxing stopped: %s", path, e)
            with contextlib.suppress(av.error.FFmpegError):  # the frames the decoder still holds
                yield from stream.codec_context.decode(None)
            return
        try:
            frames = packet.decode()
        except av.error.FFmpegError as e:
            log.debug("video %s: packet at pts %s not decoded: %s", path, packet.pts, e)
            yield None
            continue
        yield from frames


def displayed(rgb: np.ndarray, rotation: int) -> np.ndarray:
    """The frame (H, W, 3) as shown: turned `rotation` degrees counter-clockwise (a multiple of 90)."""
    k = (rotation // 90) % 4
    return rgb if k == 0 else np.ascontiguousarray(np.rot90(rgb, k))


def _rotation(container, stream) -> int:
    """The display rotation of the first decoded frame, rounded to 0/90/180/270 (0 when none or unreadable)."""
    try:
        frame = next(container.decode(stream))
        deg = float(getattr(frame, "rotation", 0) or 0)
    except Exception:  # no decodable frame here: the count below decides whether the video is usable
        return 0
    return int(round(deg / 90.0)) % 4 * 90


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

    if path.stat().st_size == 0:
        raise InputError(f"video {path} is an empty file (0 bytes)")
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise InputError(f"{path} has no video stream")
            if container.format.name in _IMAGE_FORMATS or container.format.name.endswith("_pipe"):
                raise InputError(
                    f"{path} is a single image ({container.format.name}), not a video; give a "
                    "video file or a folder of frames"
                )
            s = container.streams.video[0]
            rate = float(s.average_rate) if s.average_rate else fps
            width, height, count = s.codec_context.width, s.codec_context.height, s.frames
            rotation = _rotation(container, s)
            if count == 0:  # container without a frame count: count by demuxing (no decode)
                container.seek(0)
                count = sum(1 for p in container.demux(s) if p.size)
    except InputError:
        raise
    except av.error.InvalidDataError as e:
        raise InputError(
            f"cannot read video {path}: not a video file, or one cut short before its index ({e.strerror})"
        ) from e
    except Exception as e:  # PyAV raises many types for garbage input
        raise InputError(f"cannot read video {path}: {e.__class__.__name__}: {e}") from e
    if count == 0 or width == 0:
        raise InputError(f"video {path} has no frames")
    if rotation in (90, 270):
        width, height = height, width
    return FrameSource(path, rate, width, height, count, rotation)


class VideoWriter:
    """Writes RGB frames to an H.264 file under a temporary name; `close()` renames it into place.

    Use as a context manager: on an exception the partial file is removed and nothing appears at `path`.
    `rotation` (0, 90, 180, 270 degrees counter-clockwise): frames of `width` x `height` as shown are
    stored turned back, with the container's display rotation set (as a phone writes portrait video).
    """

    def __init__(
        self,
        path: str | Path,
        fps: float,
        width: int,
        height: int,
        crf: int = 18,
        preset: str = "veryfast",
        rotation: int = 0,
    ):
        from fractions import Fraction

        import av

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = tmp_sibling(self.path)  # the name's suffix stays last: PyAV picks the container by it
        try:
            self._c = av.open(str(self.tmp), mode="w")
        except Exception as e:
            raise InputError(f"cannot write {self.path}: {e}") from e
        rate = Fraction(fps).limit_denominator(1001)
        self._s = self._c.add_stream("libx264", rate=rate)
        self.rotation = int(rotation) % 360
        if self.rotation in (90, 270):
            width, height = height, width
        self._s.width, self._s.height = width, height
        if self.rotation:
            self._s.set_display_rotation(self.rotation)
        self._s.pix_fmt = "yuv420p"
        self._s.options = {"crf": str(crf), "preset": preset}  # libx264 speed/size trade-off
        self.frames_written = 0

    def write(self, rgb: np.ndarray) -> None:
        import av

        if self.rotation:
            rgb = np.rot90(rgb, -(self.rotation // 90))  # stored as decoded; `displayed` turns it back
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


def is_rgbd_folder(path: Path) -> bool:
    """An RGB-D sequence: a folder with depth.txt (TUM) or color/ and depth/ subfolders."""
    path = Path(path)
    return path.is_dir() and (
        (path / "depth.txt").is_file() or ((path / "color").is_dir() and (path / "depth").is_dir())
    )


def is_video_path(path: Path) -> bool:
    """True when `path` names a video file by its suffix (the writers' choice: else a PNG folder)."""
    return Path(path).suffix.lower() in VIDEO_SUFFIXES


def _mask_png_params() -> list[int]:
    """No row filter, run-length zlib: a 720p mask in about half the time of the default filters."""
    import cv2

    return [
        cv2.IMWRITE_PNG_COMPRESSION,
        1,
        cv2.IMWRITE_PNG_FILTER,
        cv2.IMWRITE_PNG_FILTER_NONE,
        cv2.IMWRITE_PNG_STRATEGY,
        cv2.IMWRITE_PNG_STRATEGY_RLE,
    ]


class PngFolder:
    """A folder of 000000.png, 000001.png ... written under a temporary name, renamed into place on close.

    `write(image)` takes RGB (H, W, 3) or grey (H, W) uint8. Use as a context manager: on an exception
    the partial folder is removed and an existing folder at `path` is left as it was.
    """

    def __init__(self, path: str | os.PathLike, fast: bool = False):
        self.path = Path(path)
        self._params = _mask_png_params() if fast else []
        self._stack = contextlib.ExitStack()
        self.n = 0

    def __enter__(self):
        self.folder = self._stack.enter_context(atomic_path(self.path))
        self.folder.mkdir(parents=True)
        return self

    def write(self, image: np.ndarray) -> None:
        import cv2

        img = image[..., ::-1] if image.ndim == 3 else image  # cv2 writes BGR
        if not cv2.imwrite(str(self.folder / f"{self.n:06d}.png"), img, self._params):
            raise OSError(f"cannot write {self.folder / f'{self.n:06d}.png'}")
        self.n += 1

    def __exit__(self, *exc):
        return self._stack.__exit__(*exc)


class FrameSink:
    """Composited frames out: an H.264 file for a video suffix (.mp4 ...), else a folder of PNG frames."""

    def __init__(self, path: str | os.PathLike, fps: float, width: int, height: int, preset: str = "superfast"):
        self.path = Path(path)
        self._sink = (
            VideoWriter(self.path, fps, width, height, preset=preset)
            if is_video_path(self.path)
            else PngFolder(self.path)
        )

    def __enter__(self):
        self._sink = self._sink.__enter__()
        return self

    def write(self, rgb: np.ndarray) -> None:
        self._sink.write(rgb)

    def __exit__(self, *exc):
        return self._sink.__exit__(*exc)


# ---- output paths: refuse what the command did not write ------------------------------------------

OutputKind = Literal["video", "frames", "masks", "poses"]
_LEFTOVER = r"^\.tmp-\d+-[0-9a-f]{8}-"


def output_kind(path: Path) -> OutputKind:
    """ "video" for a video suffix, else "frames" (a PNG folder)."""
    return "video" if is_video_path(path) else "frames"


def claim_output(
    path: str | os.PathLike,
    kind: OutputKind,
    what: str,
    overwrite: bool = False,
    inputs: tuple = (),
    written_before: bool = False,
) -> None:
    """Check before any work that writing `path` loses nothing the command did not write; InputError if not.

    A missing path is fine. An existing one is refused unless `overwrite` (or `written_before`: the
    caller's own record says it wrote this path), and even then only when it holds nothing but the
    kind of file written here (a folder of 000000.png... for frames and masks, a
    video file for a video, a TUM text file for poses). The current folder, a folder above it, a
    workspace, and any of `inputs` (or a folder holding one) are always refused. Temporaries that a
    killed run left beside `path` (`.tmp-<pid>-...-NAME` of a dead process, holding only that kind of
    file) are removed first.
    """
    path = Path(path)
    remove_leftovers(path, kind)
    full = path.resolve()
    if full == Path.cwd().resolve() or full in Path.cwd().resolve().parents:
        raise InputError(f"{what} {path} is the current folder (or one above it); give a new name")
    for inp in inputs:
        if inp is None:
            continue
        inp = Path(inp).resolve()
        if full == inp or full in inp.parents:
            raise InputError(f"{what} {path} is (or holds) an input of this command; give another name")
    if not path.exists() and not path.is_symlink():
        _check_parent_writable(path, what)
        return
    if (path / "manifest.json").is_file():
        raise InputError(f"{what} {path} is a workspace; give a new name")
    if kind in ("frames", "masks"):
        if not path.is_dir() or path.is_symlink():
            raise InputError(
                f"{what} {path} exists and is not a folder; give a new folder name (or a .mp4 name for a video)"
                if kind == "frames"
                else f"{what} {path} exists and is not a folder; give a new folder name"
            )
        entries = list(path.iterdir())
        if not entries:
            return
        foreign = [e.name for e in entries if not (e.is_file() and FRAME_FILE.match(e.name))]
        if foreign:
            raise InputError(
                f"{what} {path} holds files this command did not write ({foreign[0]}"
                f"{', ...' if len(foreign) > 1 else ''}); give a new or empty folder"
            )
        if not (overwrite or written_before):
            raise InputError(
                f"{what} {path} already holds {len(entries)} PNG files; pass --overwrite to "
                "replace them, or give a new folder"
            )
        return
    if path.is_dir():
        raise InputError(f"{what} {path} is a folder; give a file name")
    if not (overwrite or written_before):
        raise InputError(f"{what} {path} exists; pass --overwrite to replace it, or give a new name")
    if kind == "video" and not is_video_path(path):
        raise InputError(f"{what} {path} is not a video file; give a new name")
    if kind == "poses" and not _looks_like_tum(path):
        raise InputError(f"{what} {path} is not a TUM poses file; give a new name")


def remove_leftovers(path: str | os.PathLike, kind: OutputKind) -> list[Path]:
    """Remove the temporaries of `path` that a killed run left beside it (dead writer, our kind only)."""
    path = Path(path)
    parent = path.parent
    if not parent.is_dir():
        return []
    pattern = re.compile(_LEFTOVER + re.escape(path.name) + "$")
    removed = []
    for p in parent.iterdir():
        if not pattern.match(p.name) or owner_alive(p.name):
            continue
        if p.is_dir() and not p.is_symlink():
            if any(not (e.is_file() and FRAME_FILE.match(e.name)) for e in p.iterdir()):
                continue  # not only what the writers here produce: leave it
        elif kind in ("frames", "masks"):
            continue
        remove(p)
        removed.append(p)
        log.info("removed %s, left by an interrupted run", p)
    return removed


def _check_parent_writable(path: Path, what: str) -> None:
    """InputError unless `path` can be created: its nearest existing ancestor is a writable folder.

    Creates nothing (a command failing later leaves no empty folder behind)."""
    parent = path.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"cannot write {what} {path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"cannot write {what} {path}: {parent} is not writable")


def _looks_like_tum(path: Path) -> bool:
    """Every line is blank, a # comment or 8 numbers (nan allowed): what `write_tum` writes."""
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                parts = line.split()
                if not parts or parts[0].startswith("#"):
                    continue
                if len(parts) != 8:
                    return False
                [float(v) for v in parts]
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return True


def decoded_frames(source: FrameSource) -> Iterator:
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


def read_ahead(frames: Iterator, depth: int = 4) -> Iterator:
    """The items of `frames` (e.g. `FrameSource.frames()`), produced by a thread of their own up to `depth`
    ahead of the consumer: PyAV's decoding and colour conversion release the GIL, so the next frames are
    decoded while this one is worked on. An error of the producer is raised here, in order; closing the
    returned iterator (or leaving a loop over it) stops the thread and closes `frames` there."""
    import queue
    import threading

    items: queue.Queue = queue.Queue(maxsize=max(1, depth))
    stop = threading.Event()
    end = object()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                items.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        from .thread_names import name_native

        name_native()
        it = iter(frames)
        try:
            for item in it:
                if not put((None, item)):
                    return
            put((None, end))
        except BaseException as e:  # handed to the consumer, in order
            put((e, None))
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()

    thread = threading.Thread(target=produce, name="frame-decoder", daemon=True)
    thread.start()
    try:
        while True:
            error, item = items.get()
            if error is not None:
                raise error
            if item is end:
                return
            yield item
    finally:
        stop.set()
        thread.join()
