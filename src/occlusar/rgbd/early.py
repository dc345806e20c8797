"""The first frames of a sequence decoded on a thread of its own, from the command's start.

`occlusar fuse` spends its first second or so on one core, importing its compiled kernels (numba) and
setting numba up. Decoding the PNGs (about 12 CPU ms a 640x480 pair, inside OpenCV, which releases the GIL) fills the
other core meanwhile. The decoded pairs wait, as the files' uint8 colour and uint16 depth, until the
tracker's read-ahead takes them. At most `EARLY_BYTES` of them are decoded, so the memory does not grow
with the sequence; the tracker's own read-ahead decodes the rest.

Only OpenCV and numpy run on the thread: it imports nothing while the main thread imports.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future

import numpy as np

from .io import RGBDFrame, RGBDSequence

EARLY_BYTES = 96 << 20
"""Most bytes of decoded frames held (64 pairs at 640x480)."""


class EarlyDecode:
    """Decodes `frames[:count]` in order on a daemon thread; `take(k)` hands frame k over once."""

    def __init__(self, seq: RGBDSequence, frames: list[RGBDFrame], max_bytes: int = EARLY_BYTES):
        self.seq = seq
        per_frame = seq.width * seq.height * 5  # 3 bytes of colour and 2 of depth a pixel
        self.count = min(len(frames), max(0, max_bytes // max(per_frame, 1)))
        self._frames = frames[: self.count]
        self._slots: list[Future | None] = [Future() for _ in range(self.count)]
        self._stop = threading.Event()
        # a daemon: a read stuck in the file system must not hold up the exit
        self._thread = threading.Thread(target=self._run, name="early-decode", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        for frame, slot in zip(self._frames, list(self._slots)):
            if self._stop.is_set():
                return
            try:
                slot.set_result(self.seq.read_raw(frame))
            except BaseException as e:  # FrameError and the rest: raised where the frame is taken
                slot.set_exception(e)

    def take(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame k's colour (H, W, 3) uint8 and depth (H, W) float32 metres, as `RGBDSequence.read` gives
        them (FrameError likewise); waits for the thread if it has not got there. Each frame once."""
        slot, self._slots[k] = self._slots[k], None
        if slot is None:
            raise RuntimeError(f"early decode: frame {k} taken twice")
        rgb, depth_raw = slot.result()
        return rgb, self.seq.depth_metres(self._frames[k], depth_raw)

    def stop(self) -> None:
        """Decode no further frames, and drop those not taken."""
        self._stop.set()
        self._slots = [None] * self.count
