"""Integration: the real CLI on 7 Middlebury temple photos (ground-truth cameras), kill + resume, rerun skip."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from occlusar.pipeline.dense import DENSE_STAGES
from occlusar.sfm.colmap_adapter import read_model
from occlusar.sfm.evaluate import evaluate_against_truth, read_middlebury_par
from occlusar.sfm.pipeline import STAGES as SFM_STAGES

# A connected arc of the ring (in this set 2-3 share no verified matches; 3-5 link to the rest via 11-16)
NAMES = [f"templeSR{i:04d}.png" for i in (6, 7, 8, 9, 10, 1, 2)]


def _cmd(photos, ws):
    # sequential pairs (the large-set scheme; with 7 photos it pairs them all), exhaustive is in test_reconstruct_cli
    return [sys.executable, "-m", "occlusar", "reconstruct", str(photos), "-w", str(ws), "--matcher", "sequential"]


def _stages(ws):
    p = ws / "manifest.json"
    return json.loads(p.read_text())["stages"] if p.exists() else {}


@pytest.mark.slow
@pytest.mark.shared
def test_temple_seven_views(shared_datasets, tmp_path):
    src = shared_datasets / "temple_sparse_ring"
    photos = tmp_path / "temple7"
    photos.mkdir()
    for n in NAMES:
        shutil.copy(src / n, photos / n)
    ws = tmp_path / "ws"

    # kill -9 once the run is past feature extraction, then resume
    proc = subprocess.Popen(_cmd(photos, ws), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and proc.poll() is None:
        st = _stages(ws)
        if st.get("features", {}).get("status") == "done":
            break
        time.sleep(0.05)
    killed = proc.poll() is None
    if killed:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert killed, "the run finished before it could be killed"
    assert _stages(ws).get("mapping", {}).get("status") != "done"

    out = subprocess.run(_cmd(photos, ws), capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "7 / 7" in out.stdout
    model = read_model(ws / "sparse")
    truth, _ = read_middlebury_par(src / "templeSR_par.txt")
    ev = evaluate_against_truth(model, {n: truth[n] for n in NAMES})
    assert ev["num_registered"] == 7
    assert ev["rotation_deg_median"] < 1.0
    assert ev["centre_err_rel_median"] < 0.02
    m = _stages(ws)["mapping"]["stats"]
    assert m["mean_reprojection_error_px"] < 1.0 and m["num_points"] > 300

    before = _stages(ws)
    again = subprocess.run(_cmd(photos, ws), capture_output=True, text=True, timeout=120)
    assert again.returncode == 0
    # every stage skipped: the SfM stages (alignment included) and the dense + mesh stages, none rerun
    assert again.stdout.count("skipped (done)") == len(SFM_STAGES) + len(DENSE_STAGES)
    assert _stages(ws) == before
    assert (ws / "pairs.txt").read_text().count("\n") == 21


@pytest.mark.slow
@pytest.mark.shared
def test_temple_ring_principal_point_refined_without_the_true_k(shared_datasets, tmp_path):
    """All 16 views, no K given: auto frees the principal point (the set's is 17 px off the centre) and the
    cameras' rotation error falls to what the true K gives (0.81 deg median with the point held at the centre)."""
    src = shared_datasets / "temple_sparse_ring"
    photos = tmp_path / "temple16"
    photos.mkdir()
    for p in sorted(src.glob("templeSR*.png")):
        shutil.copy(p, photos / p.name)
    ws = tmp_path / "ws"
    out = subprocess.run(_cmd(photos, ws) + ["--until", "sfm"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "principal point" in out.stdout and "refined (-" in out.stdout
    assert "distortion" in out.stdout and "kept (" in out.stdout  # a real lens: k1 shifts the border 2.5 px
    pp = _stages(ws)["mapping"]["stats"]["principal_point"]
    assert pp["mode"] == "auto" and pp["refined"]
    truth, K = read_middlebury_par(src / "templeSR_par.txt")
    dx, dy = pp["cameras"]["1"]["shift_px"]
    true_dx, true_dy = K["templeSR0001.png"][0, 2] + 0.5 - 320, K["templeSR0001.png"][1, 2] + 0.5 - 240
    assert abs(dx - true_dx) < 4 and abs(dy - true_dy) < 4
    ev = evaluate_against_truth(read_model(ws / "sparse"), truth)
    assert ev["num_registered"] == 16
    assert ev["rotation_deg_median"] <= 0.3
