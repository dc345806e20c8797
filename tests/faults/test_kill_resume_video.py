"""`track` and `fuse` killed with SIGKILL at each of their stages resume: the rerun exits 0 with the outputs of
an uninterrupted run, and no temporary of a killed run is left in the workspace or beside the outputs.

Kill points: `kill_hook.kill_at` for a stage's start ("<stage>") and just before its
n-th write-then-rename ("<stage>@<n>": a complete temporary beside its final name, the manifest still
"running"); inside a loop, where nothing is renamed, code injected into the process SIGKILLs it at the n-th
frame (the tracker's or the fuse tracker's step), and the pose file, written after the tracking stage, is
killed just before its rename the same way. As in test_kill_resume.py one workspace is killed at every
point in turn; each rerun must get past the point it was killed at.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from tests.faults.conftest import run_cli
from tests.faults.kill_hook import kill_at


def _kill_at_call(target: str, n: int) -> str:
    """Python source for run_cli's `inject`: SIGKILL this process at the n-th call of `module.Class.method`."""
    module, cls, meth = target.rsplit(".", 2)
    return (
        f"import importlib, os, signal\n_c = getattr(importlib.import_module({module!r}), {cls!r})\n"
        f"_f, _n = _c.{meth}, [0]\n"
        f"def _kill(*a, **k):\n    _n[0] += 1\n    if _n[0] == {n}:\n        os.kill(os.getpid(), signal.SIGKILL)\n"
        f"    return _f(*a, **k)\n_c.{meth} = _kill\n"
    )


def _kill_before_rename_of(name: str) -> str:
    """`inject` source: SIGKILL just before a temporary is renamed onto a file called `name` (outside a stage,
    where the OCCLUSAR_KILL_AT hook does not count renames)."""
    return (
        "import os, signal\nfrom pathlib import Path\nimport occlusar.atomic as _a\n_r = _a.replace\n"
        f"def _kill(src, dst):\n    if Path(dst).name == {name!r}:\n        os.kill(os.getpid(), signal.SIGKILL)\n"
        "    return _r(src, dst)\n_a.replace = _kill\n"
    )


def _run(*args, kill: str | None = None, inject: str | None = None):
    t0 = time.perf_counter()
    code = "".join(c for c in (kill_at(kill) if kill else None, inject) if c)
    run = run_cli(*args, inject=code or None)
    return run, time.perf_counter() - t0


def _stages(ws: Path) -> dict:
    return json.loads((ws / "manifest.json").read_text())["stages"]


def _temporaries(*roots: Path) -> list[Path]:
    return [p for r in roots for p in r.rglob(".tmp-*")]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _poses(path: Path) -> np.ndarray:
    """(N, 8) t tx ty tz qx qy qz qw, nan rows for frames without a pose."""
    return np.loadtxt(path, ndmin=2)


def _kill_in_turn(points, args, roots) -> dict:
    """Run `args` killed at each (label, kill, inject, extra args, check) in turn, then to the end; returns the
    seconds of the run after each kill (until the next kill, or the final run's end). `check()` asserts what
    the kill left."""
    rerun_s, prev = {}, None
    for label, kill, inject, extra, check in points:
        run, t = _run(*args, *extra, kill=kill, inject=inject)
        if prev:
            rerun_s[prev] = t
        assert run.returncode == -signal.SIGKILL, f"not killed at {label}:\n{run}"
        check()
        prev = label
    run, rerun_s[prev] = _run(*args)
    assert run.returncode == 0, str(run)
    assert "Traceback" not in run.stderr
    assert _temporaries(*roots) == []  # the leftovers of every killed run are gone
    return rerun_s


# ---------------------------------------------------------------------------------------------- track


def test_track_killed_at_each_stage_resumes_with_the_same_poses(sfm_workspace, tmp_path):
    clean_ws, ws, out = tmp_path / "clean", tmp_path / "ws", tmp_path / "out"
    shutil.copytree(sfm_workspace.ws, clean_ws)
    shutil.copytree(sfm_workspace.ws, ws)
    out.mkdir()
    clip = sfm_workspace.clip
    run = run_cli("track", clip, "-w", clean_ws, "--poses", tmp_path / "expected.txt", "--rebuild-map")
    assert run.returncode == 0, str(run)
    expected = _poses(tmp_path / "expected.txt")
    assert len(expected) == 6 and np.isfinite(expected[:, 1:]).all(axis=1).sum() >= 4  # frames really tracked

    def map_running(temporary: bool):
        def check():
            assert _stages(ws)["tracking_map"]["status"] == "running"
            assert bool(_temporaries(ws / "tracking")) == temporary, "the hook fired at the wrong point"

        return check

    def map_done_no_poses():
        assert _stages(ws)["tracking_map"]["status"] == "done"
        assert _temporaries(ws) == []  # the map temporary of the killed build is gone (no write lock took it)
        assert not (out / "p.txt").exists()

    def poses_temporary():
        assert not (out / "p.txt").exists() and [p.name[-6:] for p in _temporaries(out)] == ["-p.txt"]

    # the first run forces a rebuild of the fixture's (complete) map, so that the map stage really runs
    points = [
        ("tracking_map start", "tracking_map", None, ["--rebuild-map"], map_running(False)),
        ("tracking_map before rename", "tracking_map@1", None, [], map_running(True)),
        (
            "tracking, frame 3 of 6",
            None,
            _kill_at_call("occlusar.track.tracker.Tracker.process", 3),
            [],
            map_done_no_poses,
        ),
        ("poses before rename", None, _kill_before_rename_of("p.txt"), [], poses_temporary),
    ]
    rerun_s = _kill_in_turn(points, ["track", clip, "-w", ws, "--poses", out / "p.txt"], [ws, out])
    assert _sha(ws / "tracking" / "map.npz") == _sha(clean_ws / "tracking" / "map.npz")
    got = _poses(out / "p.txt")
    assert got.shape == expected.shape
    assert (np.isnan(got) == np.isnan(expected)).all()  # the same frames tracked
    # measured: byte-identical to the uninterrupted run (the tracker is deterministic)
    assert (out / "p.txt").read_bytes() == (tmp_path / "expected.txt").read_bytes()
    print("track: seconds of the run after each kill:", {k: round(v, 1) for k, v in rerun_s.items()})


# ----------------------------------------------------------------------------------------------- fuse


@pytest.fixture(scope="module")
def rgbd(tmp_path_factory) -> Path:
    """A 320x240 synthetic Kinect-noise RGB-D sequence (TUM layout); the tests fuse its first 10 frames."""
    from occlusar.synth.generate import SynthConfig, generate_scene

    root = tmp_path_factory.mktemp("kill_rgbd")
    generate_scene(
        root,
        SynthConfig(
            n_photos=0,
            n_frames=40,
            video_width=320,
            video_height=240,
            rgbd_noise=True,
            video_frames=False,
            texture_px=128,
            truth_depth=False,
        ),
    )
    return root / "rgbd"


def _mesh(ws: Path) -> tuple[int, np.ndarray, float]:
    """Face count, vertices (V, 3) in lexicographic order, and area of the workspace's scene.ply."""
    import trimesh

    m = trimesh.load(ws / "mesh" / "scene.ply", process=False)
    v = np.asarray(m.vertices)
    return len(m.faces), v[np.lexsort(v.T[::-1])], float(m.area)


def test_fuse_killed_at_start_mid_sequence_and_mid_write_resumes_with_the_same_outputs(rgbd, tmp_path):
    clean_ws, ws = tmp_path / "clean", tmp_path / "ws"
    fuse = ["fuse", rgbd, "--max-frames", "10", "--voxel-size", "0.02"]
    run = run_cli(*fuse, "-w", clean_ws)
    assert run.returncode == 0, str(run)
    assert _poses(clean_ws / "trajectory.txt").shape == (10, 8)

    def running(*present: str, temporary: bool):
        def check():
            assert _stages(ws)["fuse"]["status"] == "running"
            assert [n for n in ("trajectory.txt", "mesh/scene.ply") if (ws / n).exists()] == list(present)
            assert bool(_temporaries(ws)) == temporary, "the hook fired at the wrong point"

        return check

    points = [
        ("fuse start", "fuse", None, [], running(temporary=False)),
        ("frame 5 of 10", None, _kill_at_call("occlusar.rgbd.fuse.Tracker.step", 5), [], running(temporary=False)),
        ("trajectory before rename", "fuse@1", None, [], running(temporary=True)),
        ("scene.ply before rename", "fuse@2", None, [], running("trajectory.txt", temporary=True)),
        ("scene.obj before rename", "fuse@3", None, [], running("trajectory.txt", "mesh/scene.ply", temporary=True)),
    ]
    rerun_s = _kill_in_turn(points, [*fuse, "-w", ws], [ws])
    assert _stages(ws)["fuse"]["status"] == "done"
    # measured: the trajectory is byte-identical over repeated runs (ICP and TSDF deterministic here)
    assert (ws / "trajectory.txt").read_bytes() == (clean_ws / "trajectory.txt").read_bytes()
    # Open3D's mesh extraction runs multi-threaded: vertex order (so the file's bytes) varies from run to run,
    # the vertices and faces do not (measured over ten runs)
    faces, vertices, area = _mesh(ws)
    faces0, vertices0, area0 = _mesh(clean_ws)
    assert faces == faces0 and np.array_equal(vertices, vertices0) and area == pytest.approx(area0, rel=1e-9)
    print("fuse: seconds of the run after each kill:", {k: round(v, 1) for k, v in rerun_s.items()})


# ---------------------------------------------------------------------------------------------- keyframes

KEYFRAMES_RUN = """
import sys
from pathlib import Path
from occlusar.sfm.keyframes import KeyframeConfig
from occlusar.sfm.video_frames import run_keyframes
from occlusar.workspace import Workspace

ws = Workspace(Path(sys.argv[1]))
with ws.write_lock("reconstruct"):  # as reconstruct VIDEO runs it: the lock removes a dead run's temporaries
    run_keyframes(ws, Path(sys.argv[2]), KeyframeConfig())
"""


def _keyframes(ws: Path, video: Path, kill: str | None = None):
    import subprocess
    import sys

    code = (kill_at(kill) if kill else "") + KEYFRAMES_RUN
    return subprocess.run([sys.executable, "-c", code, str(ws), str(video)], capture_output=True, text=True)


def _keyframe_files(ws: Path) -> dict:
    return {p.name: _sha(p) for p in sorted((ws / "keyframes").iterdir())}


@pytest.mark.slow
def test_keyframes_killed_before_each_rename_resume_with_the_same_frames(tmp_path):
    """The keyframes stage of `reconstruct VIDEO` killed before renaming its folder of frames, then before
    renaming keyframes.json onto it: the rerun writes the frames and record of an uninterrupted run."""
    from tests.faults.conftest import SAMPLE

    video = SAMPLE / "video.mp4"
    clean = _keyframes(tmp_path / "clean", video)
    assert clean.returncode == 0, clean.stderr
    ws = tmp_path / "ws"
    for n, left in ((1, "no frames"), (2, "the frames, no record")):
        run = _keyframes(ws, video, kill=f"keyframes@{n}")
        assert run.returncode == -signal.SIGKILL, f"not killed before rename {n}: {run.stderr[-2000:]}"
        assert _stages(ws)["keyframes"]["status"] == "running" and _temporaries(ws), left
        assert (ws / "keyframes").is_dir() == (n == 2) and not (ws / "keyframes.json").exists(), left
    run = _keyframes(ws, video)
    assert run.returncode == 0 and "Traceback" not in run.stderr, run.stderr
    assert _stages(ws)["keyframes"]["status"] == "done" and _temporaries(ws) == []
    assert _keyframe_files(ws) == _keyframe_files(tmp_path / "clean")
    got, want = (json.loads((w / "keyframes.json").read_text()) for w in (ws, tmp_path / "clean"))
    assert got == want and len(got["keyframes"]) >= 2
