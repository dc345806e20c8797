"""What keeps the studio safe by default: a local address, a free port, a workspace opened read-only while
another occlusar writes it, and file names that stay inside the workspace.

The web server itself (viser's) serves only the files of its prebuilt client (URL segments `..` are refused);
the workspace's data reaches the page through the studio's websocket messages, never as files by URL.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import ipaddress
import json
import logging
import os
import re
import socket
from collections.abc import Iterator
from pathlib import Path

from ..errors import InputError

log = logging.getLogger(__name__)

LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")
SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")


def is_local(host: str) -> bool:
    """Whether `host` is a loopback address (only this machine can reach the studio)."""
    if host in LOCAL_HOSTS:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_port(host: str, port: int) -> None:
    """InputError (one line) when `port` on `host` cannot be bound: in use, or not an address of this machine.
    Port 0 (any free port) always passes."""
    if not 0 <= int(port) <= 65535:
        raise InputError(f"--port must be 0-65535, got {port}")
    if port == 0:
        return
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, int(port)))
        except OSError as e:
            if e.errno in (98, 48):  # EADDRINUSE on Linux, macOS
                raise InputError(
                    f"port {port} on {host} is in use (another studio or server?); choose another with --port"
                ) from None
            raise InputError(f"cannot listen on {host}:{port}: {e.strerror}") from None


def writer_of(lock_path: Path) -> str | None:
    """Who holds the workspace's write lock (`Workspace.lock_path`, an flock), or None when nobody does.

    The holder writes its pid into the file and empties it on release, so an empty file or a dead pid means
    free without touching the lock (a poll must never make a starting `reconstruct` find it taken); only a
    live pid is confirmed with a shared lock taken and dropped at once, which fails exactly while a writer
    holds the exclusive one.
    """
    try:
        info = json.loads(lock_path.read_text() or "{}")
        pid = int(info["pid"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        pass  # alive, another user's
    try:
        fd = os.open(lock_path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    except BlockingIOError:
        return f"occlusar {info.get('command', '?')} (pid {pid}, since {info.get('since', '?')})"
    finally:
        os.close(fd)


def workspace_file(root: Path, name: str, folder: str = "studio") -> Path:
    """root/folder/name for a file name typed in the page: a plain name (no folders, no `..`, no leading
    dot), so whatever is typed the file lands inside the workspace."""
    name = str(name).strip()
    if not SAFE_NAME.fullmatch(name) or ".." in name:
        raise InputError(f"file name {name!r}: use letters, digits, '_', '-' and '.', no folders")
    path = (Path(root) / folder / name).resolve()
    if Path(root).resolve() not in path.parents:
        raise InputError(f"file name {name!r} leaves the workspace")
    return path


class SavedFile:
    """A workspace file the studio reads and saves (the placement), which other studios on the same workspace
    (other terminals, their pages) may save too.

    A save replaces the file only while it holds what this studio last read or wrote (its sha256); when
    another studio saved in between, the save is refused with one line saying so, and the same save asked
    again replaces it (the user has seen the line). Check and write hold an flock on a lock file beside it,
    so two studios saving at the same moment cannot both pass the check; the write itself is atomic.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.seen = self.digest()
        self._refused: str | None = None

    def digest(self) -> str | None:
        """sha256 of the file's bytes, None when there is no file."""
        try:
            return hashlib.sha256(self.path.read_bytes()).hexdigest()
        except FileNotFoundError:
            return None
        except OSError as e:
            raise InputError(f"cannot read {self.path}: {e.strerror}") from None

    def mark_read(self) -> None:
        """The file as it is now is what this studio shows (just read, or loaded again)."""
        self.seen, self._refused = self.digest(), None

    def changed(self) -> bool:
        """Whether someone else wrote the file since this studio last read or saved it."""
        return self.digest() != self.seen

    @contextlib.contextmanager
    def saving(self) -> Iterator[Path]:
        """Hold the lock, refuse (InputError) when another studio saved since, yield the path to write."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path.with_name(f".{self.path.name}.lock"), os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            now = self.digest()
            if now != self.seen and now != self._refused:
                self._refused = now
                raise InputError(
                    f"{self.path} was saved by another studio since this one read it: press Load saved to see "
                    "it, or save again to replace it"
                )
            yield self.path
            self.mark_read()
        finally:
            os.close(fd)  # releases the flock
