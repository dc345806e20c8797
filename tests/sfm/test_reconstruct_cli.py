"""`occlusar reconstruct` on bad input: one-line error, non-zero exit, no traceback, workspace kept."""

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from tests.cli_runner import run_cli_process


def _run(*args, cwd=None):
    p = run_cli_process("reconstruct", *args, cwd=cwd)
    return p.returncode, p.stdout, p.stderr


def _error_line(stderr):
    assert "Traceback" not in stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert lines and lines[-1].startswith("error: ")
    assert sum(ln.startswith("error: ") for ln in lines) == 1
    return lines[-1]


def _noise(path, seed):
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8).repeat(2, 0).repeat(2, 1)
    Image.fromarray(img).save(path, quality=92)


def _photos_none(d):
    pass


def _photos_empty(d):
    d.mkdir()


def _photos_text(d):
    d.mkdir()
    (d / "a.jpg").write_text("not a jpeg")


def _photos_one(d):
    d.mkdir()
    _noise(d / "a.jpg", 0)


@pytest.mark.parametrize(
    "make, message",
    [
        (_photos_none, "does not exist"),
        (_photos_empty, "is empty"),
        (_photos_text, "no readable images"),
        (_photos_one, "only one readable image"),
    ],
    ids=["missing", "empty", "text-only", "one-photo"],
)
def test_missing_empty_and_imageless_folders(tmp_path, make, message):
    make(tmp_path / "photos")
    rc, _, err = _run(tmp_path / "photos", "-w", tmp_path / "ws")
    assert rc == 2 and message in _error_line(err)
    if make is _photos_text:
        assert "skipping a.jpg" in err


def test_non_overlapping_photos_then_other_photo_set(tmp_path):
    a = tmp_path / "a"
    a.mkdir()
    for i in range(3):
        _noise(a / f"{i}.jpg", i)
    (a / "broken.jpg").write_bytes((a / "0.jpg").read_bytes()[:500])
    (a / "notes.md").write_text("# notes")
    ws = tmp_path / "ws"
    rc, _, err = _run(a, "-w", ws)
    line = _error_line(err)
    assert rc == 3 and "nothing could be reconstructed" in line and "registered: none" in line
    assert "skipping broken.jpg: corrupt" in err and "skipping notes.md: not an image" in err
    manifest = json.loads((ws / "manifest.json").read_text())
    assert manifest["stages"]["features"]["status"] == "done"
    assert manifest["stages"]["mapping"]["status"] == "failed"
    b = tmp_path / "b"
    b.mkdir()
    for i in range(2):
        _noise(b / f"{i}.jpg", 10 + i)
    rc, _, err = _run(b, "-w", ws)
    assert rc == 2 and "belongs to another photos set" in _error_line(err)
    after = json.loads((ws / "manifest.json").read_text())
    assert after == manifest and (ws / "database.db").exists()


_HOLDER = """
import sys, time
from occlusar.workspace import Workspace
with Workspace(sys.argv[1]).write_lock("reconstruct"):
    print("locked", flush=True)
    time.sleep(60)
"""


def test_second_reconstruct_on_a_workspace_is_refused(tmp_path):
    photos = tmp_path / "p"
    photos.mkdir()
    for i in range(2):
        _noise(photos / f"{i}.jpg", i)
    ws = tmp_path / "ws"
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(ws)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        rc, _, err = _run(photos, "-w", ws)
        line = _error_line(err)
        assert rc == 2 and f"is being written by occlusar reconstruct (pid {holder.pid}, since" in line
        assert not (ws / "manifest.json").exists()  # the refused run wrote nothing
    finally:
        holder.kill()
        holder.wait()
