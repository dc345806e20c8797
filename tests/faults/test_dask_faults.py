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
from tests.faults.reconstruct_runs import (
    N_PHOTOS,
    fault_env,
    generate_photos,
    reconstruct_argv,
    run,
    sha,
    stages,
    temporaries,
)

distributed = pytest.importorskip("distributed")

CLUSTER = """
import sys, time
from distributed import LocalCluster
if __name__ == "__main__":
    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=50)
    print(c.scheduler_address, flush=True)
    while True:
        time.sleep(1)
"""


def _reconstruct_args(photos: Path, ws: Path, *extra) -> list[str]:
    return reconstruct_argv(photos, ws, "--no-texture", *extra, quiet=True)


def _run(args: list[str]) -> CliRun:
    return run(args)[0]


class Cluster:
    """A LocalCluster (scheduler + 2 worker processes) in its own process group, so that it can be killed."""

    def __enter__(self):
        self.proc = subprocess.Popen(
            [sys.executable, "-c", CLUSTER], stdout=subprocess.PIPE, text=True, env=fault_env(), start_new_session=True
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
        {p.name: sha(p) for p in sorted(folder.glob("*.npz")) if not p.name.startswith(".tmp-")}
        if folder.is_dir()
        else {}
    )


@pytest.fixture(scope="module")
def sfm_done(tmp_path_factory) -> tuple[Path, Path, dict]:
    """(photos, a workspace reconstructed up to the undistorted views, the depth maps of a local run from it)."""
    root = tmp_path_factory.mktemp("dask_faults")
    photos, ws = generate_photos(root), root / "ws"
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
            env=fault_env(),
        )
        _first_view_then(ws, proc, lambda: os.kill(victim, signal.SIGKILL))
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0 and "Traceback" not in err, err
        assert victim not in cluster.worker_pids()  # it really died (its nanny started another)
    assert _depth(ws) == expected
    assert stages(ws)["depth"]["status"] == "done"
    rerun = _run(_reconstruct_args(photos, ws, "--until", "depth"))  # every stage done: skipped
    assert rerun.returncode == 0, str(rerun)
    assert temporaries(ws) == []  # what the killed worker left is gone


@pytest.mark.slow
def test_the_scheduler_gone_mid_stage_is_one_line_and_a_rerun_resumes(sfm_done, tmp_path):
    photos, base, expected = sfm_done
    ws = tmp_path / "ws"
    shutil.copytree(base, ws)
    with Cluster() as cluster:
        args = _reconstruct_args(photos, ws, "--until", "depth", "--executor", "dask", "--scheduler", cluster.address)
        proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=fault_env())
        _first_view_then(ws, proc, cluster.kill)
        out, err = proc.communicate(timeout=600)
    run = CliRun(args[3:], proc.returncode, out, err)
    assert_one_line_error(run, 3, "lost the Dask scheduler", cluster.address, "rerun to resume")
    assert stages(ws)["depth"]["status"] == "failed"
    kept = _depth(ws)
    assert 1 <= len(kept) < N_PHOTOS and all(expected[n] == h for n, h in kept.items())
    rerun = _run(_reconstruct_args(photos, ws, "--until", "depth"))
    assert rerun.returncode == 0, str(rerun)
    assert stages(ws)["depth"]["stats"]["computed"] == N_PHOTOS - len(kept)
    assert _depth(ws) == expected
    assert temporaries(ws) == []
