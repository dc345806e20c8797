"""The project's helper threads named in the kernel too (Linux `prctl(PR_SET_NAME)`), so that per-thread CPU
read from /proc (`top -H`, `benchmarks/composite_cli_speed.py`) says which thread is which: Python 3.11
names a thread for Python alone, every native thread of the process is "python" there."""

from __future__ import annotations

import threading

_PR_SET_NAME = 15
_prctl = []


def name_native(name: str | None = None) -> None:
    """Give the calling thread `name` (default: its Python name), cut to the kernel's 15 bytes; nothing
    where prctl is missing (not Linux). Usable as a ThreadPoolExecutor's `initializer`."""
    if not _prctl:
        try:
            import ctypes

            _prctl.append(ctypes.CDLL(None, use_errno=True).prctl)
        except (OSError, AttributeError):
            _prctl.append(None)
    if _prctl[0] is None:
        return
    raw = (name or threading.current_thread().name).encode("utf-8", "replace")[:15]
    try:
        _prctl[0](_PR_SET_NAME, raw, 0, 0, 0)
    except Exception:  # a name is a convenience: never a failure  # noqa: BLE001
        pass
