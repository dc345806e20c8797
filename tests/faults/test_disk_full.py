"""A disk that fills during reconstruct (a depth map, the mesh, a texture page): one line naming the file,
the stage recorded failed, no temporary left, and the rerun after space is freed completes with the
outputs of an uninterrupted run.

The full disk is simulated in the command's process (`DISK_FULL_SOURCE`, run before the CLI starts): in
the given stage, the n-th call of a writer fails as it does on a full file system (numpy's savez raises
OSError(ENOSPC) without a file name; cv2.imwrite and Open3D's mesh writer return False), and from then on
the file system reports no free space. `--workers 1` keeps the per-view writes in that process.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.faults.conftest import CliRun, assert_one_line_error
from tests.faults.test_kill_resume import _outputs, _stages, _temporaries

DISK_FULL_SOURCE = """
import contextlib as _contextlib, errno as _errno, os as _os
import cv2 as _cv2, numpy as _np, open3d as _o3d
import occlusar.workspace as _workspace

_name, _, _n = {target!r}.partition("@")
_state = {{"stage": None, "count": 0, "full": False}}
_run_stage = _workspace.Workspace.run_stage


@_contextlib.contextmanager
def _run_stage_noting(self, name, *args, **kwargs):
    with _run_stage(self, name, *args, **kwargs) as st:
        outer = dict(_state)
        _state.update(stage=None if st.skipped else name, count=0)
        try:
            yield st
        finally:
            _state.update(stage=outer["stage"], count=outer["count"])


def _fills_now() -> bool:
    if _state["stage"] == _name and not _state["full"]:
        _state["count"] += 1
        _state["full"] = _state["count"] == int(_n)
    return _state["full"]


def _failing(write, how):
    def wrapped(*args, **kwargs):
        if _fills_now():
            if how == "raise":  # what write() raises on a full disk: no file name
                raise OSError(_errno.ENOSPC, "No space left on device")
            return False  # how cv2 and Open3D writers fail
        return write(*args, **kwargs)
    return wrapped


_statvfs = _os.statvfs


class _Full:
    def __init__(self, st):
        self.f_frsize, self.f_bavail = st.f_frsize, 0


def _statvfs_full(path):
    return _Full(_statvfs(path)) if _state["full"] else _statvfs(path)


_workspace.Workspace.run_stage = _run_stage_noting
_np.savez_compressed = _failing(_np.savez_compressed, "raise")
_o3d.io.write_triangle_mesh = _failing(_o3d.io.write_triangle_mesh, "false")
_cv2.imwrite = _failing(_cv2.imwrite, "false")
_os.statvfs = _statvfs_full
"""

# (stage, its n-th write that fails, where the file it names lies in the workspace)
POINTS = [("depth", 3, "depth/"), ("mesh", 1, "mesh/"), ("texture", 1, "mesh/scene_textured")]


def _reconstruct(photos: Path, ws: Path, full: str | None = None) -> CliRun:
    args = ["reconstruct", str(photos), "-w", str(ws), "--quality", "draft", "--workers", "1"]
    main = "\nimport sys\nfrom occlusar.cli import main\nmain(sys.argv[1:])\n"
    start = ["-c", DISK_FULL_SOURCE.format(target=full) + main] if full else ["-m", "occlusar"]
    p = subprocess.run([sys.executable, *start, "-q", *args], capture_output=True, text=True, timeout=600)
    return CliRun(["-q", *args], p.returncode, p.stdout, p.stderr)


@pytest.fixture(scope="module")
def photos(tmp_path_factory) -> Path:
    from occlusar.synth.generate import SynthConfig, generate_scene

    root = tmp_path_factory.mktemp("disk_full_scene")
    generate_scene(
        root,
        SynthConfig(
            n_photos=8,
            n_frames=1,
            rgbd=False,
            video_frames=False,
            photo_width=400,
            photo_height=300,
            texture_px=512,
            truth_depth=False,
        ),
    )
    return root / "photos"


@pytest.mark.slow
def test_disk_full_in_each_dense_stage_then_rerun_completes_as_uninterrupted(photos, tmp_path):
    ref = _reconstruct(photos, tmp_path / "ref")
    assert ref.returncode == 0, str(ref)

    ws = tmp_path / "ws"
    for stage, n, where in POINTS:
        run = _reconstruct(photos, ws, full=f"{stage}@{n}")
        line = assert_one_line_error(run, 1, "no space left on device", str(ws / where))
        assert ".tmp-" not in line  # the file being written, not its temporary
        stages = _stages(ws)
        assert stages[stage]["status"] == "failed" and "No space left on device" in stages[stage]["error"], stage
        assert all(stages[s]["status"] == "done" for s in stages if s != stage), stages
        assert _temporaries(ws) == [], stage
    rerun = _reconstruct(photos, ws)  # space freed
    assert rerun.returncode == 0, str(rerun)
    assert all(rec["status"] == "done" for rec in _stages(ws).values())
    got, want = _outputs(ws), _outputs(tmp_path / "ref")
    exact = ("registered", "sparse", "depth")  # byte for byte up to the depth maps
    assert {k: got[k] for k in exact} == {k: want[k] for k in exact}
    # Poisson meshing is multi-threaded: two uninterrupted runs agree up to a face or two and ~1e-6 of the area
    assert got["faces"] == pytest.approx(want["faces"], rel=2e-3)
    assert got["area"] == pytest.approx(want["area"], rel=1e-3)
    pages = sorted(p.name for p in (ws / "mesh").glob("scene_textured*"))
    assert pages == sorted(p.name for p in (tmp_path / "ref" / "mesh").glob("scene_textured*"))
    assert json.loads((ws / "manifest.json").read_text())["stages"]["texture"]["status"] == "done"
