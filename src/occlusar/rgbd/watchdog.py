"""A time budget for calls that may never return (a dependency's native code that hangs).

A call stuck in C++ cannot be interrupted from Python: no exception reaches a thread that never returns to
the interpreter. So `CallBudget.run` runs each call in a worker thread and waits for it at most the budget;
past it the caller gets StageFailed naming what hung, and the normal error path follows (the stage recorded
"failed" in the manifest, one line to the user, exit code 3). This works because the calls it guards release
the GIL while they run (occlusar's numba kernels do, as did Open3D's tensor TSDF calls), so the waiting thread
keeps running. The stuck worker is a daemon thread, and since a process with a thread stuck in a native
library may then block in the library's teardown at exit, the process ends with os._exit at interpreter
exit while such a thread is still alive (after the standard streams and log handlers are flushed).
"""

from __future__ import annotations

import atexit
import logging
import os
import queue
import sys
import threading
from collections.abc import Callable
from typing import Any

from ..errors import StageFailed

log = logging.getLogger(__name__)

_stuck: list[threading.Thread] = []  # workers left inside a call that outlived its budget


class CallBudget:
    """Runs calls one at a time in a daemon worker thread and waits for each at most `seconds` (0 = no limit,
    the call runs in the caller's thread). Not for concurrent use: one caller at a time."""

    def __init__(self, seconds: float, stage: str):
        self.seconds, self.stage = float(seconds), stage
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._worker: threading.Thread | None = None
        self._broken = False

    def run(self, what: str, fn: Callable[..., Any], *args, **kwargs) -> Any:
        """fn(*args, **kwargs), or StageFailed "<stage>: <what> did not finish within N s ..." past the budget.

        Exceptions of fn reach the caller unchanged."""
        if self.seconds <= 0:
            return fn(*args, **kwargs)
        if self._broken:
            raise StageFailed(f"{self.stage}: an earlier call is still stuck; cannot run {what}")
        if self._worker is None:
            self._worker = threading.Thread(target=self._serve, name=f"{self.stage}-budget", daemon=True)
            self._worker.start()
        box: dict = {}
        done = threading.Event()
        self._jobs.put((fn, args, kwargs, box, done))
        if not done.wait(self.seconds):
            self._broken = True
            self._jobs.put(None)  # the worker ends if the stuck call ever returns
            _stuck.append(self._worker)
            raise StageFailed(
                f"{self.stage}: {what} did not finish within {self.seconds:g} s (stuck in a library call?); stopped"
            )
        if "error" in box:
            raise box["error"]
        return box["value"]

    def close(self) -> None:
        """End the worker (after its current call, if it is not stuck); `run` starts a new one if needed."""
        if self._worker is not None and not self._broken:
            self._jobs.put(None)
            self._worker = None

    def __enter__(self) -> CallBudget:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _serve(self) -> None:
        while (job := self._jobs.get()) is not None:
            fn, args, kwargs, box, done = job
            try:
                box["value"] = fn(*args, **kwargs)
            except BaseException as e:  # handed to the caller, raised there
                box["error"] = e
            finally:
                done.set()
                # hold nothing while idle: a volume kept alive by this thread outlives its library's teardown
                # (Open3D then reports leaked memory and the process exits with code 1)
                job = fn = args = kwargs = box = done = None


def stuck_threads() -> list[threading.Thread]:
    """Workers still inside a call that outlived its budget."""
    return [t for t in _stuck if t.is_alive()]


@atexit.register
def _exit_without_teardown() -> None:
    # atexit runs before the interpreter and the native libraries tear down; with a thread still inside a
    # library call, skip that teardown (it may wait on the stuck thread) and end now, with the exit code of
    # the StageFailed that reported it
    if not stuck_threads():
        return
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(StageFailed.exit_code)
