"""Composites of one workspace at the same time (two videos, and one video into two outputs), as subprocesses.

What they share in the workspace: the tracking map (built on first use: here both find none and build
it at once), the decimated occluder cache (composite/occluder_*.ply), the moving-occluder pass's plate
colours (composite/plate_*.npz; every run here has `--moving on --moving-masks`), the manifest's
`composite` and `tracking_map` records, and the temporary names beside every output. Each run must
complete with the same masks, moving-occluder mattes and poses as when it runs alone, the shared files must be those of a run alone, no
temporary may be left, and the composite record must list the outputs of every run (a later rerun
into any of them replaces it without --overwrite, as after runs one at a time).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.faults.conftest import SAMPLE, coloured_copy, run_cli

OBJ = SAMPLE / "virtual" / "object_front.obj"


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if k != "OCCLUSAR_KILL_AT"}
    return {**env, "PYOPENGL_PLATFORM": "egl", "OCCLUSAR_PROGRESS": "0"}


def _args(video: Path, ws: Path, out: Path) -> list[str]:
    return [
        str(a)
        for a in (
            "composite",
            video,
            "--virtual",
            OBJ,
            "-w",
            ws,
            "-o",
            out / "o.mp4",
            "--masks",
            out / "masks",
            "--poses",
            out / "poses.txt",
            "--occluder-faces",
            800,
            "--moving",
            "on",
            "--moving-masks",
            out / "moving",
        )
    ]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _masks(out: Path, folder: str = "masks") -> dict[str, str]:
    return {p.name: _sha(p) for p in sorted((out / folder).iterdir())}


def _temporaries(*roots: Path) -> list[Path]:
    return [p for r in roots for p in r.rglob(".tmp-*")]


@pytest.fixture
def two_videos(sfm_workspace, tmp_path) -> tuple[Path, Path]:
    """The fixture's clip (frames 0-5 of the sample video) and frames 6-11 of it."""
    from occlusar.video_io import VideoWriter, open_frames

    src = open_frames(SAMPLE / "video.mp4")
    b = tmp_path / "b.mp4"
    with VideoWriter(b, src.fps, src.width, src.height) as w:
        for i, _, rgb in src.frames():
            if 6 <= i < 12:
                w.write(rgb)
            elif i >= 12:
                break
    return sfm_workspace.clip, b


def _workspace(sfm_workspace, dst: Path) -> Path:
    """A copy of the sparse workspace with the sample's true mesh (coloured: the moving-occluder pass compares
    the frames with it) as its scene mesh and no tracking map yet."""
    shutil.copytree(sfm_workspace.ws, dst)
    coloured_copy(SAMPLE / "truth" / "scene.ply", dst / "mesh" / "scene.ply")
    (dst / "tracking" / "map.npz").unlink()
    return dst


@pytest.mark.slow
def test_composites_of_one_workspace_at_once_complete_as_alone(sfm_workspace, two_videos, tmp_path):
    a, b = two_videos
    jobs = [("a1", a), ("b", b), ("a2", a)]  # two videos, and the first one again into another output

    alone_ws = _workspace(sfm_workspace, tmp_path / "ws_alone")
    for name, video in jobs[:2]:
        run = run_cli(*_args(video, alone_ws, tmp_path / "alone" / name))
        assert run.returncode == 0, str(run)

    ws = _workspace(sfm_workspace, tmp_path / "ws")
    outs = {name: tmp_path / "together" / name for name, _ in jobs}
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "occlusar", "-q", *_args(video, ws, outs[name])],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=_env(),
        )
        for name, video in jobs
    ]
    results = [p.communicate(timeout=600) for p in procs]
    for p, (name, _), (_, err) in zip(procs, jobs, results):
        assert p.returncode == 0 and "Traceback" not in err, f"{name}: exit {p.returncode}\n{err}"

    # each run's outputs are those of a run alone
    for name, alone in (("a1", "a1"), ("a2", "a1"), ("b", "b")):
        assert _masks(outs[name]) == _masks(tmp_path / "alone" / alone), name
        assert _masks(outs[name], "moving") == _masks(tmp_path / "alone" / alone, "moving"), name
        got, want = (np.loadtxt(d / "poses.txt", ndmin=2) for d in (outs[name], tmp_path / "alone" / alone))
        assert got.shape == want.shape and np.allclose(got, want, equal_nan=True), name
        assert (outs[name] / "o.mp4").stat().st_size > 0
    # the shared files are those of a run alone
    assert _sha(ws / "tracking" / "map.npz") == _sha(alone_ws / "tracking" / "map.npz")
    caches = [sorted((w / "composite").glob("occluder_*.ply")) for w in (ws, alone_ws)]
    assert [len(c) for c in caches] == [1, 1] and _sha(caches[0][0]) == _sha(caches[1][0])
    plates = [sorted((w / "composite").glob("plate_*.npz")) for w in (ws, alone_ws)]  # the moving pass's cache
    assert [len(c) for c in plates] == [1, 1]  # named by the mesh file's fingerprint: the names differ
    with np.load(plates[0][0]) as got, np.load(plates[1][0]) as want:
        assert np.array_equal(got["colors"], want["colors"])
    assert _temporaries(ws, tmp_path / "together") == []
    # the record knows every run's outputs
    stages = json.loads((ws / "manifest.json").read_text())["stages"]
    assert stages["composite"]["status"] == "done" and stages["tracking_map"]["status"] == "done"
    written = set(stages["composite"]["stats"]["written"])
    for name, _ in jobs:
        assert {str((outs[name] / f).resolve()) for f in ("o.mp4", "masks", "poses.txt", "moving")} <= written, name
    # so a rerun into any of them replaces it, as after runs one at a time
    rerun = run_cli(*_args(a, ws, outs["b"]), "--force")
    assert rerun.returncode == 0, str(rerun)
    assert _masks(outs["b"]) == _masks(outs["a1"])
