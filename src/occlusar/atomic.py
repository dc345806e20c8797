"""Write-then-rename helpers: an output either exists complete under its final name, or not at all.

Temporaries are named `.tmp-<pid>-<random>-<name>` beside their final path, so that a run taking a
workspace's write lock can tell the leftovers of a dead process (removed by `remove_stale_temporaries`)
from those of a live one (kept: a reader command may be writing its cache at that moment). Nothing reads a
`.tmp-*` name as a result.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path

from .errors import StageFailed

TMP_PREFIX = ".tmp-"
_TMP_RE = re.compile(r"^\.tmp-(\d+)-[0-9a-f]{8}-")


def tmp_sibling(path: Path) -> Path:
    """A fresh temporary name beside `path`, carrying this process id."""
    path = Path(path)
    return path.with_name(f"{TMP_PREFIX}{os.getpid()}-{uuid.uuid4().hex[:8]}-{path.name}")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary sibling of `path` (file or folder) to write; rename it onto `path` on success.

    On an exception the temporary is removed and an existing `path` is left untouched. The name of
    `path` is kept at the end of the temporary name so that writers choosing a format by extension work.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_sibling(path)
    try:
        yield tmp
        replace(tmp, path)
    except OSError as e:
        if e.filename is None and e.errno in FULL_DISK:  # a write() error names no file: name the output
            raise OSError(e.errno, e.strerror, str(path)) from e
        raise
    finally:
        remove(tmp)


FULL_DISK = (errno.ENOSPC, errno.EDQUOT)
LOW_SPACE_BYTES = 1 << 20
"""Free space below which a writer's bare failure (a library that returns False) reads as a full disk."""


def write_failed(path: str | os.PathLike, what: str = "could not write"):
    """The error for a writer that failed without saying why (cv2.imwrite, Open3D's writers return False):
    OSError(ENOSPC) naming `path` when its file system is (nearly) full, else StageFailed naming it."""
    path = Path(path)
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    try:
        st = os.statvfs(parent)
        free = st.f_bavail * st.f_frsize
    except OSError:
        free = LOW_SPACE_BYTES
    if free < LOW_SPACE_BYTES:
        return OSError(errno.ENOSPC, "No space left on device", str(path))
    return StageFailed(f"{what} {path}")


@contextlib.contextmanager
def scratch_dir(parent: str | os.PathLike, label: str) -> Iterator[Path]:
    """A temporary folder in `parent` (named like the other temporaries), removed on exit."""
    p = tmp_sibling(Path(parent) / label)
    p.mkdir(parents=True)
    try:
        yield p
    finally:
        remove(p)


def replace(src: Path, dst: Path) -> None:
    """Move `src` onto `dst`, replacing a file or a whole folder (the old folder is removed after)."""
    src, dst = Path(src), Path(dst)
    if dst.is_dir() and not dst.is_symlink():
        old = tmp_sibling(dst)
        os.replace(dst, old)
        os.replace(src, dst)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(src, dst)


def remove(path: Path) -> None:
    """Remove a file or folder if present."""
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink(missing_ok=True)


def is_temporary(name: str) -> bool:
    """True for a name written by these helpers (or any `.tmp-*` name)."""
    return name.startswith(TMP_PREFIX)


def owner_alive(name: str) -> bool:
    """True when the process named in a temporary's name (`.tmp-<pid>-...`) is still running."""
    m = _TMP_RE.match(name)
    if not m:
        return False  # no process id in the name: nobody can be writing it under the write lock
    pid = int(m.group(1))
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return not _zombie(pid)


def _zombie(pid: int) -> bool:
    """A killed process that its parent has not reaped yet (no init reaps orphans in some containers)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[0] == b"Z"
    except (OSError, IndexError):
        return False


def remove_stale_temporaries(root: str | os.PathLike) -> list[Path]:
    """Remove every `.tmp-*` file or folder under `root` whose writing process is gone; returns them."""
    removed = []
    for dirpath, dirnames, filenames in os.walk(root):
        for name in list(dirnames) + filenames:
            if is_temporary(name) and not owner_alive(name):
                p = Path(dirpath) / name
                remove(p)
                removed.append(p)
        dirnames[:] = [d for d in dirnames if not is_temporary(d)]
    return removed


def write_json(path: str | os.PathLike, obj) -> None:
    """Write `obj` as indented JSON atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


def _json_default(o):
    import numpy as np

    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
