"""A full disk, unit by unit: atomic_path names the output, writers that only return False, no retry of a
full disk by the executor, the CLI line names the file rather than its temporary."""

from __future__ import annotations

import errno
import os

import pytest

from occlusar import atomic
from occlusar.atomic import atomic_path, write_failed
from occlusar.cli import _os_error_line
from occlusar.errors import StageFailed
from occlusar.executors import Executor, ExecutorConfig


def test_a_write_error_without_a_file_name_names_the_output(tmp_path):
    out = tmp_path / "depth" / "a.npz"
    with pytest.raises(OSError) as e:
        with atomic_path(out) as tmp:
            tmp.write_bytes(b"partial")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(out)
    assert list(out.parent.iterdir()) == []  # the temporary is gone, nothing at the final name


def test_other_errors_pass_unchanged(tmp_path):
    with pytest.raises(OSError) as e:
        with atomic_path(tmp_path / "a.txt"):
            raise OSError(errno.EIO, "I/O error")
    assert e.value.filename is None


def test_a_bare_writer_failure_reads_as_a_full_disk_only_when_it_is(tmp_path, monkeypatch):
    assert isinstance(write_failed(tmp_path / "mesh" / "scene.ply"), StageFailed)
    real = os.statvfs

    class Full:
        f_frsize, f_bavail = 4096, 3

    monkeypatch.setattr(atomic.os, "statvfs", lambda p: Full() if str(p).startswith(str(tmp_path)) else real(p))
    err = write_failed(tmp_path / "mesh" / "scene.ply")  # mesh/ does not exist yet: its parent is asked
    assert isinstance(err, OSError) and err.errno == errno.ENOSPC and err.filename == str(tmp_path / "mesh/scene.ply")


def _full(item):
    _full.calls += 1
    raise OSError(errno.ENOSPC, "No space left on device", f"/ws/depth/{item}.npz")


def test_the_executor_does_not_retry_a_full_disk():
    _full.calls = 0
    with pytest.raises(OSError) as e, Executor(ExecutorConfig(workers=1)) as ex:
        ex.map(_full, ["a", "b"])
    assert e.value.errno == errno.ENOSPC and _full.calls == 1


def test_the_error_line_names_the_file_not_its_temporary():
    line = _os_error_line(OSError(errno.ENOSPC, "No space left on device", "/ws/mesh/.tmp-4242-0123abcd-scene.ply"))
    assert line == "error: no space left on device: /ws/mesh/scene.ply"
    assert (
        _os_error_line(OSError(errno.EACCES, "Permission denied", "/ws/.tmp-x"))
        == "error: Permission denied: /ws/.tmp-x"
    )  # not a temporary's name: as given
