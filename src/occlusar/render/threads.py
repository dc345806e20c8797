"""The composite's helper threads: a reader (a pose per frame, from frames a decoder thread decodes ahead),
a finisher (the frame's work after its renders, `InOrder`) and a writer (encode + PNGs).

Decoding, tracking, H.264 encoding and PNG writing release the GIL (OpenCV, PyAV, libx264), so in
threads they overlap the rendering of the frame in between. Each thread keeps at most a few frames
waiting and hands its errors to the main thread.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Protocol

import numpy as np

from ..thread_names import name_native
from ..video_io import read_ahead

TIMED = ("decode", "tracking", "rendering", "compositing", "encode", "write_masks")
"""Keys of the per-run seconds: reader (decode: its wait for the decoder thread; tracking), main (rendering,
compositing), writer (the rest)."""


class PoseSource(Protocol):
    """A pose per frame (a poses file, a tracker): what the reader thread asks for each decoded frame."""

    def cam_from_world(self, i: int, rgb: np.ndarray) -> np.ndarray | None:
        """cam_from_world (4, 4) of frame `i` (RGB (H, W, 3) uint8), or None without a pose."""

    def describe_failure(self, n: int) -> str:
        """The one-line reason when none of the `n` frames got a pose, starting with "0/n frames"."""


def _ahead_hook(poses):
    """The pose source's `ahead(rgb, k)` (optional: a frame that comes after `k` more `cam_from_world`
    calls, for work the source can start early, e.g. the tracker's refresh SIFT), or None."""
    return getattr(poses, "ahead", None)


class PosedFrames:
    """Decoded frames with their poses, (i, time, rgb, cam_from_world | None), from a reader thread.

    At most `depth` frames wait. Iterate inside `with`: leaving it stops the thread. An error in the
    thread is raised by the iteration. When the pose source has `ahead(rgb, k)`, the reader keeps the next
    `lookahead` decoded frames beside the one it asks a pose for (from the second frame on: the first is
    not held up) and shows each to the source once, `k` frames before its pose is asked for.
    """

    _END = object()

    def __init__(self, src, poses: PoseSource, seconds: dict, depth: int = 2, lookahead: int = 3):
        import queue
        import threading

        self.src, self.poses, self.seconds = src, poses, seconds
        self.lookahead = lookahead
        self.queue: queue.Queue = queue.Queue(maxsize=depth)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="composite-reader", daemon=True)

    def _put(self, item) -> bool:
        import queue

        while not self.stop.is_set():
            try:
                self.queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _run(self) -> None:
        name_native()
        sec = self.seconds
        frames = read_ahead(self.src.frames())  # decoded in a thread of its own, overlapping the tracking
        ahead = _ahead_hook(self.poses)
        held: deque = deque()  # decoded frames not yet posed, in order
        ended, first = False, True
        try:
            while not self.stop.is_set():
                c = time.perf_counter()
                while not ended and (not held or (ahead is not None and not first and len(held) <= self.lookahead)):
                    item = next(frames, None)
                    if item is None:
                        ended = True
                    else:
                        held.append(item)
                        if len(held) > 1:
                            ahead(item[2], len(held) - 1)
                sec["decode"] += time.perf_counter() - c
                if not held:
                    break
                i, ti, rgb = held.popleft()
                first = False
                c = time.perf_counter()
                cfw = self.poses.cam_from_world(i, rgb)
                sec["tracking"] += time.perf_counter() - c
                if not self._put((i, ti, rgb, cfw)):
                    return
        except BaseException as e:  # handed to the consumer
            self._put(e)
            return
        finally:
            frames.close()
        self._put(self._END)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()

    def __iter__(self):
        while True:
            item = self.queue.get()
            if item is self._END:
                return
            if isinstance(item, BaseException):
                raise item
            yield item


class InOrder:
    """`fn(*args)` of each `submit(*args)`, run in order by one thread of its own.

    At most `depth` calls wait; an error in the thread is raised at the next `submit` or `drain`. `close`
    (after `drain`) shuts the thread down.
    """

    def __init__(self, fn, name: str, depth: int = 2):
        from concurrent.futures import ThreadPoolExecutor

        self.fn, self.depth = fn, depth
        self.pool = ThreadPoolExecutor(1, thread_name_prefix=name, initializer=name_native)
        self.pending: deque = deque()

    def submit(self, *args) -> None:
        self.pending.append(self.pool.submit(self.fn, *args))
        while len(self.pending) > self.depth or (self.pending and self.pending[0].done()):
            self.pending.popleft().result()

    def drain(self) -> None:
        while self.pending:
            self.pending.popleft().result()

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class FrameWriters:
    """The output, comparison and mask sinks (video_io.FrameSink / PngFolder), fed in order by one thread.

    `submit(frame, mask, plain)`: frame (H, W, 3), mask (H, W) uint8 or None (= nothing visible), plain
    (the no-occlusion frame, for the comparison). At most `depth` frames wait; an error in the thread
    is raised at the next `submit` or `drain`. Shut down (`close`) before the sinks are closed.
    """

    def __init__(self, out, compare, masks, shape: tuple[int, int], seconds: dict, depth: int = 3):
        self.out, self.cmp, self.masks = out, compare, masks
        self.shape, self.seconds = shape, seconds
        self.writes = InOrder(self._write, "composite-writer", depth)
        self.first_at: tuple[float, float] | None = None
        """(time.time(), time.process_time()) when the first frame was submitted."""

    def _write(self, frame, mask, plain) -> None:
        sec = self.seconds
        c = time.perf_counter()
        self.out.write(frame)
        if self.cmp is not None:
            self.cmp.write(np.concatenate([plain, frame], axis=1))
        sec["encode"] += time.perf_counter() - c
        if self.masks is not None:
            c = time.perf_counter()
            self.masks.write(mask if mask is not None else np.zeros(self.shape, np.uint8))
            sec["write_masks"] += time.perf_counter() - c

    def submit(self, frame, mask, plain) -> None:
        if self.first_at is None:
            self.first_at = (time.time(), time.process_time())
        self.writes.submit(frame, mask, plain)

    def drain(self) -> None:
        self.writes.drain()

    def close(self) -> None:
        self.writes.close()
