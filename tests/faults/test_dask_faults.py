"""A Dask cluster that loses a worker or its scheduler in the middle of reconstruct's depth stage.

A worker SIGKILLed mid-stage: Dask runs its items again on the other worker (or on the one its nanny
restarts); the stage completes with depth maps byte-equal to a local run's. The scheduler gone: the
command stops with one line (exit 3), the views already written are kept, and a rerun (here on the local
executor) computes only the missing ones, again byte-equal to a local run.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.faults.conftest import CliRun, assert_one_line_error
from tests.faults.test_kill_resume import _sha, _stages, _temporaries

distributed = pytest.importorskip("distributed")

N_PHOTOS = 8
CLUSTER = """
import sys, time
from distributed import LocalCluster
if __name__ == "__main__":
    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=50)
    print(c.scheduler_address, flush=True)
    while True:
        time.sleep(1)
"""


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if k != "OCCLUSAR_KILL_AT"}
    return {**env, "PYOPENGL_PLATFORM": "egl", "OCCLUSAR_PROGRESS": "0"}


def _reconstruct_args(photos: Path, ws: Path, *extra) -> list[str]:
    return [
        sys.executable,
        "-m",
        "occlusar",
        "-q",
        "reconstruct",
        str(photos),
        "-w",
        str(ws),
        "--quality",
        "draft",
        "--no-texture",
        *map(str, extra),
    ]


def _run(args: list[str]) -> CliRun:
    p = subprocess.run(args, capture_output=True, text=True, env=_env(), timeout=600)
    return CliRun(args[3:], p.returncode, p.stdout, p.stderr)


class Cluster:
    """A LocalCluster (scheduler + 2 worker processes) in its own process group, so that it can be killed."""

    def __enter__(self):
        self.proc = subprocess.Popen(
            [sys.executable, "-c", CLUSTER], stdout=subprocess.PIPE, text=True, env=_env(), start_new_session=True
        )
        self.address = self.proc.stdout.readline().strip()
        assert self.address.startswith("tcp://"), "the cluster did not start"
        return self

    def worker_pids(self) -> list[int]:
        with distributed.Client(self.address, timeout=30) as c:
            return sorted(c.run(os.getpid).values())

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()

    def __exit__(self, *exc):
        self.kill()


def _first_view_then(ws: Path, proc: subprocess.Popen, action) -> None:
    """Call `action()` once the stage has written its first depth map (or give up when the command ends)."""
    while proc.poll() is None and not _depth(ws):
        time.sleep(0.05)
    action()


def _depth(ws: Path) -> dict[str, str]:
    """sha256 of each complete depth map (not the temporaries beside them)."""
    folder = ws / "depth"
    return (
        {p.name: _sha(p) for p in sorted(folder.glob("*.npz")) if not p.name.startswith(".tmp-")}
        if folder.is_dir()
        else {}
    )


@pytest.fixture(scope="module")
def sfm_done(tmp_path_factory) -> tuple[Path, Path, dict]:
    """(photos, a workspace reconstructed up to the undistorted views, the depth maps of a local run from it)."""
    from occlusar.synth.generate import SynthConfig, generate_scene

    root = tmp_path_factory.mktemp("dask_faults")
    generate_scene(
        root,
        SynthConfig(
            n_photos=N_PHOTOS,
            n_frames=1,
            rgbd=False,
            video_frames=False,
            photo_width=400,
            photo_height=300,
            texture_px=512,
            truth_depth=False,
        ),
    )
    photos, ws = root / "photos", root / "ws"
    run = _run(_reconstruct_args(photos, ws, "--until", "undistort"))
    assert run.returncode == 0, str(run)
    local = root / "local"
    shutil.copytree(ws, local)
    run = _run(_reconstruct_args(photos, local, "--until", "depth"))
    assert run.returncode == 0, str(run)
    assert len(_depth(local)) == N_PHOTOS
    return photos, ws, _depth(local)


@pytest.mark.slow
def test_a_worker_killed_mid_stage_is_replaced_and_the_stage_completes(sfm_done, tmp_path):
    photos, base, expected = sfm_done
    ws = tmp_path / "ws"
    shutil.copytree(base, ws)
    with Cluster() as cluster:
        victim = cluster.worker_pids()[0]
        proc = subprocess.Popen(
            _reconstruct_args(photos, ws, "--until", "depth", "--executor", "dask", "--scheduler", cluster.address),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=_env(),
        )
        _first_view_then(ws, proc, lambda: os.kill(victim, signal.SIGKILL))
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0 and "Traceback" not in err, err
        assert victim not in cluster.worker_pids()  # it really died (its nanny started another)
    assert _depth(ws) == expected
    assert _stages(ws)["depth"]["status"] == "done"
    rerun = _run(_reconstruct_args(photos, ws, "--until", "depth"))  # every stage done: skipped
    assert rerun.returncode == 0, str(rerun)
    assert _temporaries(ws) == []  # what the killed worker left is gone


@pytest.mark.slow
def test_the_scheduler_gone_mid_stage_is_one_line_and_a_rerun_resumes(sfm_done, tmp_path):
    photos, base, expected = sfm_done
    ws = tmp_path / "ws"
    shutil.copytree(base, ws)
    with Cluster() as cluster:
        args = _reconstruct_args(photos, ws, "--until", "depth", "--executor", "dask", "--scheduler", cluster.address)
        proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
        _first_view_then(ws, proc, cluster.kill)
        out, err = proc.communicate(timeout=600)
    run = CliRun(args[3:], proc.returncode, out, err)
    assert_one_line_error(run, 3, "lost the Dask scheduler", cluster.address, "rerun to resume")
    assert _stages(ws)["depth"]["status"] == "failed"
    kept = _depth(ws)
    assert 1 <= len(kept) < N_PHOTOS and all(expected[n] == h for n, h in kept.items())
    rerun = _run(_reconstruct_args(photos, ws, "--until", "depth"))
    assert rerun.returncode == 0, str(rerun)
    assert _stages(ws)["depth"]["stats"]["computed"] == N_PHOTOS - len(kept)
    assert _depth(ws) == expected
    assert _temporaries(ws) == []
