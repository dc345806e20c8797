"""A disk that fills during reconstruct (a depth map, the mesh, a texture page, light.json): one line naming the file,
the stage recorded failed, no temporary left, and the rerun after space is freed completes with the
outputs of an uninterrupted run.

The full disk is simulated in the command's process (`DISK_FULL_SOURCE`, run before the CLI starts): in
the given stage, the n-th call of a writer fails as it does on a full file system (numpy's savez, the depth
files' `write_npz` and, in the light stage, the JSON writer's write_text raise OSError(ENOSPC) without a
file name; cv2.imwrite and Open3D's mesh writer return False), and from then on the file system reports no
free space (the manifest, written outside the stage's body, still records the failure). `--workers 1`
keeps the per-view writes in that process.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from occlusar.light.model import read_light
from tests.faults.conftest import assert_one_line_error
from tests.faults.reconstruct_runs import generate_photos, outputs, reconstruct_argv, run, stages, temporaries

DISK_FULL_SOURCE = """
import contextlib as _contextlib, errno as _errno, os as _os, pathlib as _pathlib
import cv2 as _cv2, numpy as _np, open3d as _o3d
import occlusar.dense.depth as _depth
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
_depth.write_npz = _failing(_depth.write_npz, "raise")
_o3d.io.write_triangle_mesh = _failing(_o3d.io.write_triangle_mesh, "false")
_cv2.imwrite = _failing(_cv2.imwrite, "false")
_os.statvfs = _statvfs_full
_write_text = _pathlib.Path.write_text


def _write_text_in_stage(self, *args, **kwargs):
    if _state["stage"] == _name and _fills_now():
        raise OSError(_errno.ENOSPC, "No space left on device")
    return _write_text(self, *args, **kwargs)


if _name == "light":  # light.json (atomic.write_json); the other stages count only their own writers
    _pathlib.Path.write_text = _write_text_in_stage
"""

# (stage, its n-th write that fails, where the file it names lies in the workspace)
POINTS = [
    ("depth", 3, "depth/"),
    ("mesh", 1, "mesh/"),
    ("texture", 1, "mesh/scene_textured"),
    ("light", 1, "light.json"),
]


def _reconstruct(photos, ws, full: str | None = None, until: str = "light"):
    inject = DISK_FULL_SOURCE.format(target=full) if full else None
    return run(reconstruct_argv(photos, ws, "--workers", "1", "--until", until, inject=inject, quiet=True))[0]


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    return generate_photos(tmp_path_factory.mktemp("disk_full_scene"))


@pytest.mark.slow
def test_disk_full_in_each_dense_stage_then_rerun_completes_as_uninterrupted(photos, tmp_path):
    # the sparse half once, shared by both runs: pycolmap's CPU matcher (faiss) is not bit-reproducible run to run
    # (1-2 matches of a few pairs differ between two runs from the same descriptors), and the stages under test
    # are the dense ones
    ws = tmp_path / "ws"
    sfm = _reconstruct(photos, ws, until="sfm")
    assert sfm.returncode == 0, str(sfm)
    shutil.copytree(ws, tmp_path / "ref")
    ref = _reconstruct(photos, tmp_path / "ref")
    assert ref.returncode == 0, str(ref)

    for stage, n, where in POINTS:
        run = _reconstruct(photos, ws, full=f"{stage}@{n}")
        line = assert_one_line_error(run, 1, "no space left on device", str(ws / where))
        assert ".tmp-" not in line  # the file being written, not its temporary
        records = stages(ws)
        assert records[stage]["status"] == "failed" and "No space left on device" in records[stage]["error"], stage
        assert all(records[s]["status"] == "done" for s in records if s != stage), records
        assert temporaries(ws) == [], stage
    rerun = _reconstruct(photos, ws)  # space freed
    assert rerun.returncode == 0, str(rerun)
    assert all(rec["status"] == "done" for rec in stages(ws).values())
    got, want = outputs(ws), outputs(tmp_path / "ref")
    exact = ("registered", "sparse", "depth")  # byte for byte up to the depth maps
    assert {k: got[k] for k in exact} == {k: want[k] for k in exact}
    # Poisson meshing is multi-threaded: two uninterrupted runs agree up to a face or two and ~1e-6 of the area
    assert got["faces"] == pytest.approx(want["faces"], rel=2e-3)
    assert got["area"] == pytest.approx(want["area"], rel=1e-3)
    pages = sorted(p.name for p in (ws / "mesh").glob("scene_textured*"))
    assert pages == sorted(p.name for p in (tmp_path / "ref" / "mesh").glob("scene_textured*"))
    assert json.loads((ws / "manifest.json").read_text())["stages"]["texture"]["status"] == "done"
    got_light, want_light = (read_light(w / "light.json") for w in (ws, tmp_path / "ref"))
    assert len(got_light.keys) == len(want_light.keys)  # the light of the mesh it was estimated on: close
    assert np.allclose(got_light.sh, want_light.sh, atol=0.02)
