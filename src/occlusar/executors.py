"""Executors for per-item work (one depth map per view, one filtered depth map per view, one batch job).

A stage hands `Executor.map` a top-level function and the item names; each call `fn(item, *args)` reads
its inputs from and writes its output to the workspace itself (under a per-item name, atomically) and
returns small stats. So results do not depend on where a task ran, and a stage interrupted half-way
keeps the items that finished: its rerun submits only the missing ones.

- `local` (default): a process pool of `workers` processes (0: one per core); 1 runs the items in this
  process, one after the other. Each process gets an equal share of the cores for OpenCV's threads.
  The workers are forked from a forkserver: a fresh interpreter that imports the task modules once
  (`preload`) and never runs COLMAP's OpenMP code, so a worker starts in milliseconds with them imported.
  `Executor.start()` starts that server in the background, so a command can pay for its imports while
  it does other work (reconstruct: during SfM).
- `dask`: the tasks go to a Dask distributed scheduler (`--scheduler tcp://HOST:8786`). The workers
  must see the workspace at the same path (a shared filesystem: NFS, a cluster's scratch); that is
  checked on every worker before anything is submitted.

A failing item is tried once more; a second failure fails the stage, naming the item and the reason.
"""

from __future__ import annotations

import errno
import logging
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

from .console import progress
from .errors import InputError, StageFailed

log = logging.getLogger(__name__)

EXECUTORS = ("local", "dask")
RETRIES = 1
_BLAS_THREADS_ENV = "OPENBLAS_NUM_THREADS"


@dataclass(frozen=True)
class ExecutorConfig:
    """Where per-item work runs (not part of any stage's config: results do not depend on it)."""

    kind: str = "local"
    """local (a process pool on this machine) or dask (a Dask distributed scheduler)."""
    workers: int = 0
    """local: processes (0: one per core; 1: in this process)."""
    scheduler: str | None = None
    """dask: the scheduler's address, e.g. tcp://HOST:8786."""


def cpu_count() -> int:
    """Cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


NOT_RETRIED = (errno.ENOSPC, errno.EDQUOT, errno.EROFS)
"""OSError numbers a second try cannot cure (a full disk, a quota, a read-only file system): raised as they
are, so that the command stops with the CLI's one line naming the path."""


def _not_retried(err: BaseException) -> bool:
    return isinstance(err, OSError) and err.errno in NOT_RETRIED


def _scheduler_lost(client, err: BaseException) -> bool:
    """Whether a Dask item failed because the connection to the scheduler went away (not by its own fault)."""
    from distributed.comm import CommClosedError

    return (
        isinstance(err, CommClosedError)
        or "scheduler-connection-lost" in str(err)
        or client.status not in ("running", "connecting")
    )


def _item_failed(item: str, err: BaseException) -> StageFailed:
    reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return StageFailed(f"{item} failed twice: {reason}")


class Executor:
    """Runs `fn(item, *args)` for every item; see the module docstring. Use as a context manager."""

    def __init__(self, cfg: ExecutorConfig = ExecutorConfig(), preload: Sequence[str] = ()):
        """preload : modules the local workers import before their first item (the tasks' modules)."""
        if cfg.kind not in EXECUTORS:
            raise InputError(f"unknown executor {cfg.kind!r}; choose one of {', '.join(EXECUTORS)}")
        if cfg.kind == "dask" and not cfg.scheduler:
            raise InputError("--executor dask needs --scheduler tcp://HOST:PORT (a running Dask scheduler)")
        self.cfg = cfg
        self.preload = tuple(preload)
        self._client = None
        self._pool = None  # kept between stages: a worker loads the scene once (per-process cache)

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> Executor:
        """Begin starting the local workers' forkserver now, in the background (it imports `preload`);
        a no-op for one process and for Dask. Returns self."""
        if self.cfg.kind == "local" and self.num_workers > 1:
            _worker_context(self.preload, self._threads_per_worker())
        return self

    def _threads_per_worker(self) -> int:
        return max(1, cpu_count() // self.num_workers)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
        if self._client is not None:
            self._client.close()
            self._client = None

    @property
    def description(self) -> str:
        if self.cfg.kind == "dask":
            return f"dask at {self.cfg.scheduler}"
        return f"local, {self.num_workers} process{'es' if self.num_workers > 1 else ''}"

    @property
    def num_workers(self) -> int:
        return self.cfg.workers if self.cfg.workers > 0 else cpu_count()

    def map(
        self,
        fn: Callable,
        items: Sequence[str],
        args: tuple = (),
        desc: str = "items",
        workspace: Path | None = None,
        on_done: Callable | None = None,
    ) -> dict[str, object]:
        """{item: fn(item, *args)} for every item, in any order; raises StageFailed naming a twice-failed item.

        workspace : the workspace the tasks read and write, or a file in the folder they use (a Dask run
        checks that every worker sees it).
        on_done : called here as `on_done(item, result)` as each item finishes (e.g. to record progress).
        """
        self._on_done = on_done or (lambda item, result: None)
        items = list(items)
        if not items:
            return {}
        bar = progress(total=len(items), desc=desc, unit="item")
        try:
            if self.cfg.kind == "dask":
                return self._map_dask(fn, items, args, workspace, bar)
            if self.num_workers == 1 or len(items) == 1:
                return self._map_inline(fn, items, args, bar)
            return self._map_pool(fn, items, args, bar)
        finally:
            bar.close()

    def beside(self, fn: Callable, *args) -> Callable[[], object]:
        """Start `fn(*args)` beside the caller's own work; returns a function that waits for its result (and
        raises what `fn` raised).

        A local pool of more than one process runs it in one of its workers now (its own interpreter: no GIL
        shared with the caller); otherwise (one process, Dask) it runs in this process when its result is
        first asked for, so the work keeps its serial order. `fn` must be a top-level function, its result
        picklable, and it should write nothing: what it computes is for the caller to record and write (a
        worker is not the command's process, where its fault handling and tests' hooks live)."""
        if self.cfg.kind == "local" and self.num_workers > 1:
            future = self._local_pool().submit(fn, *args)

            def waited():
                try:
                    return future.result()
                except BrokenProcessPool:  # its worker died (killed, out of memory): once more, here
                    log.warning("the worker of %s died; running it in this process", getattr(fn, "__name__", fn))
                    self._pool = None
                    return fn(*args)

            return waited
        done: list = []

        def result():
            if not done:
                done.append(fn(*args))
            return done[0]

        return result

    # ---- local -----------------------------------------------------------------------------------
    def _map_inline(self, fn, items, args, bar) -> dict:
        out = {}
        threads = _set_cv2_threads(1)  # as in a one-process pool: 1 vs N processes compare like for like
        try:
            for it in items:
                try:
                    out[it] = fn(it, *args)
                except (InputError, StageFailed):
                    raise
                except Exception as e:  # noqa: BLE001 - retried once, then reported with the item
                    if _not_retried(e):
                        raise
                    log.warning("%s failed (%s); trying once more", it, e)
                    try:
                        out[it] = fn(it, *args)
                    except Exception as e2:  # noqa: BLE001
                        raise _item_failed(it, e2) from e2
                self._on_done(it, out[it])
                bar.update(1)
        finally:
            _set_cv2_threads(threads)
        return out

    def _map_pool(self, fn, items, args, bar) -> dict:
        out, tries = {}, {}
        pending = {self._local_pool().submit(fn, it, *args): it for it in items}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                if f not in pending:  # its item was resubmitted when a dead worker broke the pool
                    continue
                it = pending.pop(f)
                try:
                    out[it] = f.result()
                except (InputError, StageFailed):
                    raise
                except Exception as e:  # noqa: BLE001 - a crashed worker process lands here too
                    if _not_retried(e):
                        raise
                    tries[it] = tries.get(it, 0) + 1
                    if tries[it] > RETRIES:
                        raise _item_failed(it, e) from e
                    log.warning("%s failed (%s); trying once more", it, e)
                    if isinstance(e, BrokenProcessPool):  # a worker died: the pool is gone, its queue too
                        lost = [g for g in pending if not (g.done() and not g.cancelled() and g.exception() is None)]
                        lost_items = [pending.pop(g) for g in lost]  # finished results stay, to be collected
                        self._pool = None
                        pending.update({self._local_pool().submit(fn, x, *args): x for x in lost_items})
                    pending[self._local_pool().submit(fn, it, *args)] = it
                    continue
                self._on_done(it, out[it])
                bar.update(1)
        return out

    def _local_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            threads = self._threads_per_worker()
            self._pool = ProcessPoolExecutor(
                self.num_workers,
                mp_context=_worker_context(self.preload, threads),
                initializer=_init_worker,
                initargs=(threads, os.getpid()),
            )
        return self._pool

    # ---- dask ------------------------------------------------------------------------------------
    def _connect(self):
        if self._client is None:
            try:
                from distributed import Client
            except ImportError as e:  # pragma: no cover - an optional dependency
                raise InputError("--executor dask needs the 'distributed' package (pip install distributed)") from e
            if not log.isEnabledFor(logging.DEBUG):  # its connection errors reach the user as our one line
                for name in ("distributed", "distributed.client", "distributed.batched"):
                    logging.getLogger(name).setLevel(logging.CRITICAL)
            try:
                self._client = Client(self.cfg.scheduler, timeout=30)
            except (OSError, TimeoutError) as e:
                raise InputError(f"cannot reach the Dask scheduler at {self.cfg.scheduler}: {e}") from e
        return self._client

    def _map_dask(self, fn, items, args, workspace, bar) -> dict:
        from distributed import as_completed

        client = self._connect()
        if workspace is not None:
            check_workers_see(client, Path(workspace))
        futures = [
            client.submit(
                fn, it, *args, key=f"{getattr(fn, '__name__', 'task')}-{it}-{os.getpid()}", retries=RETRIES, pure=False
            )
            for it in items
        ]
        names = {f.key: it for f, it in zip(futures, items)}
        out = {}
        try:
            for f in as_completed(futures):
                it = names[f.key]
                try:
                    out[it] = f.result()
                except (InputError, StageFailed):
                    raise
                except Exception as e:  # noqa: BLE001 - dask already retried it once
                    if _not_retried(e):
                        raise
                    if _scheduler_lost(client, e):
                        raise StageFailed(
                            f"lost the Dask scheduler {self.cfg.scheduler} mid-stage, after {len(out)} "
                            f"of {len(items)} items; rerun to resume"
                        ) from e
                    raise _item_failed(it, e) from e
                self._on_done(it, out[it])
                bar.update(1)
        finally:
            client.cancel([f for f in futures if not f.done()])
        return out


def _worker_context(preload: Sequence[str], threads: int):
    """The pool's start method: forkserver, started now if it is not running, importing `preload` once.

    Not fork: forking this process after COLMAP's OpenMP code ran can hang the child. Not spawn: every
    worker would import occlusar, OpenCV, numba and pycolmap itself (about 0.7 CPU-s each) while the
    stage waits. The server is one per process (its settings are those of the first pool); modules it did
    not preload are imported by the worker. Its OpenBLAS libraries (numpy's, OpenCV's, scipy's) start with
    `threads` threads, each process's share of the cores as for OpenCV: the tasks' matrix products are
    small, and more threads only oversubscribed the cores (20 demo views with 2 workers: 9.4 s, 8.2 s
    with one BLAS thread each; depth maps the same byte for byte).
    """
    from multiprocessing import forkserver

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(preload))  # takes effect only when the server starts
    saved = os.environ.get(_BLAS_THREADS_ENV)
    os.environ[_BLAS_THREADS_ENV] = str(threads)  # read by OpenBLAS when it loads, in the server
    try:
        forkserver.ensure_running()
    finally:
        if saved is None:
            os.environ.pop(_BLAS_THREADS_ENV, None)
        else:
            os.environ[_BLAS_THREADS_ENV] = saved
    return ctx


def _init_worker(threads: int, pool_owner: int) -> None:
    """Pool worker start: OpenCV's threads, and exit when the pool's owner is gone (a killed run leaves no
    workers: each holds both ends of the pool's queue, so it would wait for work forever). A forked
    worker's parent is the forkserver, which waits for its workers before it exits (each holds its
    liveness pipe), so the worker watches the owner itself."""
    import threading

    _set_cv2_threads(threads)
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent and _alive(pool_owner):
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch, daemon=True).start()


def _alive(pid: int) -> bool:
    """Whether process `pid` runs: not gone, and not a zombie (a killed owner stays one until whoever
    started it reaps it, and that may wait for the workers first: a test runner reading their output)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False
    except (OSError, IndexError):  # pragma: no cover - no /proc
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            pass
        return True


def _set_cv2_threads(n: int) -> int:
    """Set OpenCV's thread count in this process; returns the previous one."""
    import cv2

    old = cv2.getNumThreads()
    cv2.setNumThreads(int(n))
    return old


def _sees(path: str) -> bool:
    p = Path(path)
    return p.is_file() or (p / "manifest.json").is_file()


def check_workers_see(client, root: Path) -> None:
    """InputError naming the Dask workers that cannot see `root` (a workspace's manifest.json, or a file)."""
    seen = client.run(_sees, str(root))
    if not seen:
        raise InputError(f"the Dask scheduler {client.scheduler.address} has no workers")
    blind = sorted(w for w, ok in seen.items() if not ok)
    if blind:
        raise InputError(
            f"Dask worker{'s' if len(blind) > 1 else ''} {', '.join(blind)} cannot see the workspace "
            f"{root} (the workers need it at the same path, on a shared filesystem)"
        )
