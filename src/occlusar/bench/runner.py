"""Run one `occlusar` CLI command as a subprocess: exit code, wall time, peak memory, log file.

Peak memory is the harness's one measure (occlusar.bench.harness.MemoryWatch): the larger of the
command's own high-water mark and the summed resident set of it and its workers, polled every 0.1 s.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from .harness import MemoryWatch

log = logging.getLogger(__name__)


@dataclass
class StepOutcome:
    """What one step did: status ok | failed | missing | skipped, and its cost."""

    status: str
    rc: int | None = None
    wall_s: float = 0.0
    peak_rss_mb: float = 0.0
    log: str = ""
    error: str = ""
    cmd: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


def command_exists(name: str) -> bool:
    """True when `occlusar <name>` exists (a module occlusar/commands/<name>.py)."""
    return importlib.util.find_spec(f"occlusar.commands.{name.replace('-', '_')}") is not None


def _last_error_line(log_path: Path, rc: int | None = None) -> str:
    try:
        lines = [ln.strip() for ln in log_path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    for ln in reversed(lines):
        if ln.lower().startswith(("error", "traceback")) or "Error" in ln:
            return ln[:300]
    # no error line: the exit code and the command's own last line (not a native library's report at
    # exit, such as Open3D's memory statistics)
    own = [ln for ln in lines if not ln.startswith(("[Open3D", "\x1b[")) and ln.strip("-= ")]
    return f"exit code {rc}" + (f" after: {own[-1][:240]}" if own else "")


def run_cli(args: list[str], log_path: Path, timeout_s: float = 3600.0, env: dict | None = None) -> StepOutcome:
    """Run `occlusar ARGS...` with stdout+stderr to `log_path`; never raises for a failing command."""
    cmd = [sys.executable, "-m", "occlusar", *map(str, args)]
    if not command_exists(str(args[0])):
        return StepOutcome("missing", error=f"occlusar {args[0]} does not exist (yet)", cmd=" ".join(cmd[2:]))
    log_path.parent.mkdir(parents=True, exist_ok=True)
    full_env = {**os.environ, "PYOPENGL_PLATFORM": "egl", **(env or {})}
    t0 = time.perf_counter()
    with open(log_path, "wb") as f:
        p = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=full_env)
        timer = threading.Timer(timeout_s, p.kill)
        timer.start()
        try:
            with MemoryWatch(p.pid) as mem:
                p.wait()
        finally:
            timer.cancel()
    wall = time.perf_counter() - t0
    out = StepOutcome(
        "ok" if p.returncode == 0 else "failed",
        p.returncode,
        round(wall, 2),
        round(mem.peak_mb, 1),
        str(log_path),
        cmd=" ".join(["occlusar", *map(str, args)]),
    )
    if p.returncode != 0:
        out.error = (
            "timed out" if wall >= timeout_s else _last_error_line(log_path, p.returncode)
        ) or f"exit code {p.returncode}"
        log.warning("step failed: %s -> %s", out.cmd, out.error)
    return out


def timed_call(fn, *a, **kw) -> tuple[StepOutcome, object]:
    """Run an in-process step (e.g. the bare pycolmap baseline); failures become a failed outcome."""
    t0 = time.perf_counter()
    try:
        res = fn(*a, **kw)
    except Exception as e:  # noqa: BLE001 - a benchmark records the failure and goes on
        return StepOutcome(
            "failed", wall_s=round(time.perf_counter() - t0, 2), error=f"{e.__class__.__name__}: {e}"[:300]
        ), None
    # no peak memory: in-process, getrusage would report the benchmark's own high-water mark
    return StepOutcome("ok", 0, round(time.perf_counter() - t0, 2)), res
