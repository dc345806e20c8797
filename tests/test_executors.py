"""Executors: the dense stages give the same depth maps and mesh on Dask (LocalCluster, 2 worker processes) as
on the local process pool; a failing item is retried once, then names itself; a killed distributed depth
stage resumes with only the unfinished views."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from occlusar.dense.config import dense_config_for_quality
from occlusar.dense.depth import load_depth, run_depth
from occlusar.errors import InputError, StageFailed
from occlusar.executors import Executor, ExecutorConfig, check_workers_see
from occlusar.metrics import mesh_metrics
from occlusar.pipeline.dense import DenseRunConfig, run_dense
from occlusar.synth.generate import SynthConfig, generate_scene
from occlusar.synth.truth_workspace import truth_workspace
from occlusar.workspace import Workspace

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def truth_ws(tmp_path_factory):
    """A workspace with the true cameras of a tiny synthetic scene (8 photos, 256 x 192), undistorted."""
    root = tmp_path_factory.mktemp("exec")
    generate_scene(
        root / "scene",
        SynthConfig(
            n_photos=8, n_frames=1, rgbd=False, video_frames=False, photo_width=256, photo_height=192, texture_px=256
        ),
    )
    ws = Workspace(root / "ws")
    truth_workspace(root / "scene", ws)
    run_dense(ws, DenseRunConfig("draft", until="undistort"))
    return ws


def copy_ws(ws: Workspace, dst: Path) -> Workspace:
    shutil.copytree(ws.root, dst)
    return Workspace(dst)


def test_dask_gives_the_local_depth_maps_and_mesh(truth_ws, cluster, tmp_path):
    local = copy_ws(truth_ws, tmp_path / "local")
    dask = copy_ws(truth_ws, tmp_path / "dask")
    with Executor(ExecutorConfig("local", workers=2)) as ex:
        run_dense(local, DenseRunConfig("draft", max_faces=10_000), executor=ex)
    with Executor(ExecutorConfig("dask", scheduler=cluster.scheduler_address)) as ex:
        run_dense(dask, DenseRunConfig("draft", max_faces=10_000), executor=ex)
    names = sorted(str(p.relative_to(local.root)) for p in local.root.glob("depth*/*.npz"))
    assert len(names) == 16  # 8 raw + 8 filtered depth maps
    assert names == sorted(str(p.relative_to(dask.root)) for p in dask.root.glob("depth*/*.npz"))
    valid = 0
    for n in names:
        a, b = load_depth(local.root / n), load_depth(dask.root / n)
        for k in ("depth", "confidence", "normals"):
            assert np.array_equal(a[k], b[k]), (n, k)  # bit-identical
        valid += (a["depth"] > 0).mean()
    assert valid / len(names) > 0.2
    # the mesh stage runs here either way, on bit-identical depth maps; Poisson's own threads can move a
    # vertex by ~1e-8 m or drop a face between any two runs, so the meshes are compared with a tolerance
    ma, mb = trimesh.load(local.scene_ply, process=False), trimesh.load(dask.scene_ply, process=False)
    assert len(ma.faces) > 1000
    assert abs(len(ma.faces) - len(mb.faces)) <= 0.001 * len(ma.faces)
    m = mesh_metrics(ma, mb, n_samples=20_000)
    assert m["accuracy_m"] < 1e-5 and m["completeness_m"] < 1e-5


def test_one_process_and_the_pool_give_the_same_depth_maps(truth_ws, tmp_path):
    """The worker count, the submission order (longest first) and where a view ran do not change a byte."""
    out = {}
    for workers in (1, 2):
        ws = copy_ws(truth_ws, tmp_path / f"w{workers}")
        with Executor(ExecutorConfig("local", workers=workers)) as ex:
            run_dense(ws, DenseRunConfig("draft", until="depth_filter"), executor=ex)
        assert ws.stage("depth").stats["computed"] == 8 and ws.stage("depth_filter").stats["computed"] == 8
        out[workers] = {str(p.relative_to(ws.root)): load_depth(p) for p in ws.root.glob("depth*/*.npz")}
    assert len(out[1]) == 16 and sorted(out[1]) == sorted(out[2])
    for n, a in out[1].items():
        for k in ("depth", "confidence", "normals"):
            assert np.array_equal(a[k], out[2][n][k]), (n, k)


def test_pool_workers_exit_when_their_owner_is_killed(tmp_path):
    """A SIGKILLed command leaves no pool workers behind (they hold the pool's queue and would wait forever)."""
    psutil = pytest.importorskip("psutil")
    code = (
        "import time\nfrom occlusar.executors import Executor, ExecutorConfig\n"
        "with Executor(ExecutorConfig('local', 2), preload=('occlusar.dense.depth',)).start() as ex:\n"
        "    ex.map(time.sleep, [60.0, 60.0, 60.0])\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.time() + 60
        while time.time() < deadline:  # the owner, its forkserver and two workers
            kids = psutil.Process(proc.pid).children(recursive=True)
            if len([k for k in kids if "forkserver" in " ".join(k.cmdline())]) >= 3:
                break
            time.sleep(0.2)
        else:
            pytest.fail("the pool's workers did not start")
    finally:
        proc.kill()  # not reaped yet: a zombie owner, as under a runner still reading the workers' output

    def running(k) -> bool:  # an exited orphan may stay a zombie where nothing reaps it
        try:
            return k.status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False

    deadline = time.time() + 10
    while any(running(k) for k in kids) and time.time() < deadline:
        time.sleep(0.2)
    left = [k.pid for k in kids if running(k)]
    proc.wait()
    assert not left


def test_a_worker_that_cannot_see_the_workspace_is_named(cluster, tmp_path):
    with distributed.Client(cluster.scheduler_address) as client:
        with pytest.raises(InputError, match="cannot see the workspace"):
            check_workers_see(client, tmp_path / "not_on_the_workers")


_calls: dict = {}


def _flaky(item, fail_times):
    _calls[item] = _calls.get(item, 0) + 1
    if _calls[item] <= fail_times.get(item, 0):
        raise RuntimeError(f"transient trouble with {item}")
    return item.upper()


def _die_once(item, folder):
    """SIGKILLs its worker process the first time it sees item "b"."""
    mark = Path(folder) / f"{item}.seen"
    if item == "b" and not mark.exists():
        mark.touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return item


def test_a_failed_item_is_retried_once_then_named():
    _calls.clear()
    with Executor(ExecutorConfig("local", workers=1)) as ex:
        assert ex.map(_flaky, ["a", "b"], ({"a": 1},)) == {"a": "A", "b": "B"}
        assert _calls == {"a": 2, "b": 1}
        with pytest.raises(StageFailed, match="c failed twice: transient trouble with c"):
            ex.map(_flaky, ["c"], ({"c": 2},))


def test_dask_without_a_scheduler_is_an_input_error():
    with pytest.raises(InputError, match="--scheduler"):
        Executor(ExecutorConfig("dask"))


_KILLED_RUN = """
import sys
from occlusar.dense.config import dense_config_for_quality
from occlusar.dense.depth import run_depth
from occlusar.executors import Executor, ExecutorConfig
from occlusar.workspace import Workspace
with Executor(ExecutorConfig("dask", scheduler=sys.argv[2])) as ex:
    run_depth(Workspace(sys.argv[1]), dense_config_for_quality("draft"), executor=ex)
"""


def test_killed_distributed_depth_stage_recomputes_only_the_unfinished_views(truth_ws, cluster, tmp_path):
    ws = copy_ws(truth_ws, tmp_path / "ws")
    proc = subprocess.Popen(
        [sys.executable, "-c", _KILLED_RUN, str(ws.root), cluster.scheduler_address],
        env=os.environ | {"PYTHONUNBUFFERED": "1"},
        start_new_session=True,
    )

    def finished():
        return list(ws.depth_dir.glob("*.npz")) if ws.depth_dir.exists() else []

    try:
        while proc.poll() is None and not finished():  # kill the client once the first view is written
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    with distributed.Client(cluster.scheduler_address) as client:  # tasks already running finish; the rest are dropped
        while any(client.processing().values()):
            time.sleep(0.1)
    time.sleep(0.5)
    done_before = {p.name: p.stat().st_mtime_ns for p in ws.depth_dir.glob("*.npz")}
    assert 1 <= len(done_before) < 8
    with Executor(ExecutorConfig("dask", scheduler=cluster.scheduler_address)) as ex:
        res = run_depth(Workspace(ws.root), dense_config_for_quality("draft"), executor=ex)
    print(f"killed with {len(done_before)}/8 views written; the rerun computed {res.computed}")
    assert res.computed == 8 - len(done_before)
    assert {p.name: p.stat().st_mtime_ns for p in ws.depth_dir.glob("*.npz") if p.name in done_before} == done_before
    assert len(list(ws.depth_dir.glob("*.npz"))) == 8


def test_batch_jobs_run_one_task_each_on_dask(tmp_path, cluster):
    from occlusar.bench.batch import read_jobs, run_batch

    (tmp_path / "empty").mkdir()
    f = tmp_path / "jobs.yaml"
    f.write_text(
        "jobs:\n  - {name: broken, kind: photos, dataset: empty, steps: [reconstruct]}\n"
        "  - {name: nothing_to_do, kind: photos, dataset: empty, steps: [bare]}\n"
    )
    jobs, _ = read_jobs(f)
    with Executor(ExecutorConfig("dask", scheduler=cluster.scheduler_address)) as ex:
        state = run_batch(jobs, tmp_path / "out", executor=ex)
    assert state["broken"]["status"] == "failed" and "reconstruct" in state["broken"]["error"]
    assert state["nothing_to_do"]["status"] == "done"
    assert json.loads((tmp_path / "out" / "batch_state.json").read_text())["broken"]["status"] == "failed"


def test_a_crashed_worker_process_is_replaced_and_its_item_retried(tmp_path):
    with Executor(ExecutorConfig("local", workers=2)) as ex:
        out = ex.map(_die_once, ["a", "b", "c"], (str(tmp_path),))
    assert out == {"a": "a", "b": "b", "c": "c"}


def _pid_and(value):
    if value == "fail":
        raise StageFailed("the estimate failed")
    return os.getpid(), value


def test_beside_runs_in_a_worker_with_a_pool_and_here_in_order_without():
    with Executor(ExecutorConfig("local", workers=2)) as ex:
        wait = ex.beside(_pid_and, 7)
        pid, value = wait()
        assert value == 7 and pid != os.getpid()  # another interpreter: no GIL shared with this one
        with pytest.raises(StageFailed, match="the estimate failed"):
            ex.beside(_pid_and, "fail")()  # what it raised reaches the caller as it was
    _calls.clear()
    with Executor(ExecutorConfig("local", workers=1)) as ex:
        wait = ex.beside(_flaky, "x", {})
        assert _calls == {}  # one process: nothing runs until the result is asked for, keeping the order
        assert wait() == "X" and wait() == "X" and _calls == {"x": 1}  # run once, here
