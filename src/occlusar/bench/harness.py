"""What the benchmark scripts share: timing, peak memory, CPU time and the two baselines.

Timing: `median_interleaved` runs every variant `repeat` times, interleaved (a busy moment of a shared
machine hits all variants alike), and keeps each variant's median run; compare ratios from one run.

Peak memory, one way for every script and `make bench`: `MemoryWatch` polls a process every 0.1 s and
keeps the larger of (a) the summed resident set of the process and all its descendants (worker pools)
and (b) the process's own VmHWM (the kernel's high-water mark, which also catches a spike of a
one-process command between two samples). Not getrusage: on Linux a forked child inherits the parent's
high-water mark (it survives exec), so ru_maxrss of a child can report the parent's size.

CPU time: `become_subreaper` makes orphaned workers (a local pool's forkserver) this process's children,
`reap_orphans` waits for them, and `children_cpu_s` then counts them.

Baselines: `decode_encode` (decode a video and encode it again: the floor any video-in/video-out tool
pays) and `bare_pycolmap` (pycolmap's own pipeline with its defaults, on the same working images).
"""

from __future__ import annotations

import os
import resource
import shutil
import statistics
import threading
import time
from collections.abc import Callable
from pathlib import Path

import psutil

from ..sfm.colmap_adapter import bare_sfm, read_model
from ..video_io import VideoWriter, open_frames


def median_interleaved(variants: dict[str, Callable[[], dict]], repeat: int, key: str = "wall_s") -> dict:
    """{name: the run of variants[name]() whose `key` is the median of `repeat` interleaved runs}.

    Each variant returns a dict holding `key` (seconds, or any figure to rank by); the kept run gets
    `repeats`: that figure of every run, in run order."""
    runs: dict[str, list[dict]] = {name: [] for name in variants}
    for _ in range(max(1, repeat)):
        for name, fn in variants.items():
            runs[name].append(fn())
    out = {}
    for name, rs in runs.items():
        ranked = sorted(rs, key=lambda r: r[key])
        kept = dict(ranked[(len(ranked) - 1) // 2])  # the lower median: an actual run, not an average
        kept["repeats"] = [r[key] for r in rs]
        out[name] = kept
    return out


def median_seconds(fn: Callable[[], object], repeat: int) -> tuple[float, object]:
    """(median wall seconds of `repeat` calls of fn(), the last call's result)."""
    times, res = [], None
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        res = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), res


def _vm_hwm_bytes(pid: int) -> int | None:
    """VmHWM of `pid` (bytes); None once it is gone or a zombie."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    for ln in text.splitlines():
        if ln.startswith("VmHWM:"):
            return int(ln.split()[1]) * 1024
    return None


def tree_rss_bytes(proc: psutil.Process) -> int:
    """Summed resident memory (bytes) of `proc` and all its live descendants."""
    total = 0
    try:
        family = [proc, *proc.children(recursive=True)]
    except psutil.Error:
        return 0
    for p in family:
        try:
            total += p.memory_info().rss
        except psutil.Error:
            pass
    return total


class MemoryWatch:
    """Peak memory of process `pid` and its descendants, polled in a thread until the process is gone.

    with MemoryWatch(p.pid) as mem: p.wait()  ->  mem.peak_mb, mem.samples [(t s, tree RSS bytes)]"""

    def __init__(self, pid: int, interval_s: float = 0.1):
        self.pid, self.interval_s = pid, interval_s
        self.peak_bytes = 0
        self.samples: list[tuple[float, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)

    @property
    def peak_mb(self) -> float:
        return self.peak_bytes / 2**20

    def _poll(self) -> None:
        try:
            proc = psutil.Process(self.pid)
        except psutil.Error:
            return
        t0 = time.perf_counter()
        while not self._stop.is_set():
            hwm = _vm_hwm_bytes(self.pid)
            if hwm is None:  # exited
                return
            rss = tree_rss_bytes(proc)
            self.samples.append((time.perf_counter() - t0, rss))
            self.peak_bytes = max(self.peak_bytes, hwm, rss)
            self._stop.wait(self.interval_s)

    def __enter__(self) -> MemoryWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(1.0)


def become_subreaper() -> None:
    """Have orphaned descendants re-parented to this process (Linux prctl PR_SET_CHILD_SUBREAPER), so that
    reap_orphans can wait for them and their CPU time counts in RUSAGE_CHILDREN."""
    import ctypes

    ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)


def reap_orphans(timeout_s: float = 15.0) -> None:
    """Wait for every remaining child (after the command's own wait): its orphaned forkserver and workers."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout_s:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            time.sleep(0.05)


def children_cpu_s() -> float:
    """User + system CPU seconds of the children (and their descendants) waited for so far."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def ping_pong(n_src: int, n: int) -> list[int]:
    """Source frame indices 0, 1, ..., n_src-1, n_src-2, ..., 1, 0, 1, ... of length n: a long video made of a
    short one along a smooth path, so that every stretch of the long one is a stretch of the short one."""
    period = max(2 * n_src - 2, 1)
    return [k if k < n_src else period - k for k in (i % period for i in range(n))]


def decode_encode(video: Path, out: Path, preset: str = "superfast") -> dict:
    """Decode `video` and encode it again with libx264 `preset` into `out`, as the compositor does.

    Returns frames, wall_s, fps, decode_s, encode_s."""
    src = open_frames(video)
    t_dec = t_enc = 0.0
    n = 0
    t0 = time.perf_counter()
    with VideoWriter(out, src.fps, src.width, src.height, preset=preset) as w:
        it = iter(src.frames())
        while True:
            c = time.perf_counter()
            item = next(it, None)
            t_dec += time.perf_counter() - c
            if item is None:
                break
            c = time.perf_counter()
            w.write(item[2])
            t_enc += time.perf_counter() - c
            n += 1
        c = time.perf_counter()
    t_enc += time.perf_counter() - c  # the encoder's flush at close
    wall = time.perf_counter() - t0
    return {"frames": n, "wall_s": wall, "fps": n / wall if wall > 0 else 0.0, "decode_s": t_dec, "encode_s": t_enc}


def bare_pycolmap(images: Path, out_dir: Path, log_path: Path) -> dict:
    """pycolmap's pipeline with its defaults on `images` (occlusar's working copies), in this process.

    Returns the adapter's figures (total_s, registered, ...) plus wall_s and cpu_s (every thread of
    this process) and `best_model`: the folder of the model that registered the most images (or None)."""
    shutil.rmtree(out_dir, ignore_errors=True)
    t0, c0 = time.perf_counter(), time.process_time()
    res = bare_sfm(images, out_dir, log_path)
    res = {**res, "wall_s": round(time.perf_counter() - t0, 2), "cpu_s": round(time.process_time() - c0, 2)}
    sparse = Path(out_dir) / "sparse"
    models = [d for d in sorted(sparse.iterdir()) if (d / "cameras.bin").exists()] if sparse.is_dir() else []
    best, best_n = None, -1
    for d in models:
        n = len(read_model(d).images)
        if n > best_n:
            best, best_n = d, n
    res["best_model"] = str(best) if best else None
    return res
