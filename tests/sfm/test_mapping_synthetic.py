"""The mapping stage on pycolmap's seeded synthetic scenes: poses recovered, protocol and failures."""

import json
import shutil

import pytest

from occlusar.errors import StageFailed
from occlusar.geometry import invert
from occlusar.sfm.colmap_adapter import read_model
from occlusar.sfm.evaluate import evaluate_against_truth
from occlusar.sfm.mapping import MappingConfig, run_mapping
from occlusar.workspace import Workspace
from tests.sfm.synthetic_colmap import synthetic_scene


def _workspace_with_db(tmp_path, num_images=8, seed=3, noise=0.5):
    ws = Workspace(tmp_path / "ws")
    truth = synthetic_scene(ws.database_path, num_images, 300, seed=seed, pixel_noise=noise)
    ws.images_dir.mkdir()
    with ws.run_stage("verification", {}, {}):  # stands in for the upstream stages
        pass
    names = sorted(im.name for im in truth.images.values())
    return ws, truth, names


def test_mapping_recovers_synthetic_poses(tmp_path):
    ws, truth, names = _workspace_with_db(tmp_path)
    keypoints = {n: 100 for n in names}
    res = run_mapping(ws, MappingConfig(num_threads=1), keypoints, {n: 7 for n in names})
    assert res.stats["num_registered"] == 8 and res.stats["unregistered"] == {}
    assert res.stats["mean_reprojection_error_px"] < 1.0
    model = read_model(ws.sparse_dir)
    ev = evaluate_against_truth(model, {im.name: invert(im.cam_from_world) for im in truth.images.values()})
    assert ev["num_registered"] == 8
    assert ev["rotation_deg_max"] < 0.2
    assert ev["centre_err_rel_median"] < 0.01
    again = run_mapping(ws, MappingConfig(num_threads=1), keypoints, {n: 7 for n in names})
    assert again.skipped and again.stats["num_registered"] == 8


def test_interrupted_mapping_is_rerun(tmp_path):
    ws, truth, names = _workspace_with_db(tmp_path, num_images=5, seed=5, noise=0.0)
    kp, nb = {n: 100 for n in names}, {n: 4 for n in names}
    run_mapping(ws, MappingConfig(num_threads=1), kp, nb)
    # a kill mid-mapping: record "running", model half gone
    m = json.loads(ws.manifest_path.read_text())
    m["stages"]["mapping"]["status"] = "running"
    ws.manifest_path.write_text(json.dumps(m))
    shutil.rmtree(ws.sparse_dir)
    res = run_mapping(Workspace(ws.root), MappingConfig(num_threads=1), kp, nb)
    assert not res.skipped and res.stats["num_registered"] == 5
    assert (ws.sparse_dir / "images.bin").exists()


def test_nothing_reconstructed_keeps_old_model(tmp_path):
    ws, truth, names = _workspace_with_db(tmp_path, num_images=5, seed=7, noise=0.0)
    kp, nb = {n: 100 for n in names}, {n: 4 for n in names}
    run_mapping(ws, MappingConfig(num_threads=1), kp, nb)
    before = (ws.sparse_dir / "images.bin").read_bytes()
    impossible = MappingConfig(init_min_num_inliers=100000, num_threads=1)
    with pytest.raises(StageFailed, match="nothing could be reconstructed"):
        run_mapping(ws, impossible, kp, nb)
    assert (ws.sparse_dir / "images.bin").read_bytes() == before
    assert ws.stage("mapping").status == "failed"
