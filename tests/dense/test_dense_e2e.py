"""End to end on a small synthetic scene with the true cameras: undistort -> depth -> filter -> mesh.

Asserts on the accuracy of the mesh against the true surface, on the outputs, and on resuming.
"""

import pytest
import trimesh

from occlusar.dense.config import dense_config_for_quality
from occlusar.dense.depth import run_depth
from occlusar.metrics import mesh_metrics
from occlusar.pipeline.dense import DENSE_STAGES, DenseRunConfig, run_dense
from occlusar.synth.generate import SynthConfig, generate_scene, read_truth
from occlusar.synth.truth_workspace import observed_truth_samples, truth_workspace
from occlusar.workspace import Workspace


@pytest.mark.slow
def test_dense_reconstruction_of_a_synthetic_scene(tmp_path):
    scene = tmp_path / "scene"
    generate_scene(
        scene,
        SynthConfig(
            n_photos=14, n_frames=1, rgbd=False, video_frames=False, photo_width=400, photo_height=300, texture_px=512
        ),
    )
    ws = Workspace(tmp_path / "ws")
    truth_workspace(scene, ws)
    run = run_dense(ws, DenseRunConfig("draft", max_faces=100_000))
    assert ws.scene_ply.exists() and ws.scene_obj.exists()
    assert len(list(ws.depth_previews_dir.glob("*.png"))) == 14
    st = ws.stage("mesh").stats
    assert 0 < st["faces"] <= 100_000

    truth = read_truth(scene)
    true = trimesh.load(truth.scene_ply, process=False)
    observed = observed_truth_samples(true, truth.K_photos, truth.photo_size, truth.photos_world_from_cam, 30_000)
    m = mesh_metrics(trimesh.load(ws.scene_ply, process=False), true, n_samples=30_000, true_points=observed)
    assert m["accuracy_m"] < 0.008  # measured 0.004 m (scene 10 x 5.5 x 3 m, 400 px photos)
    assert m["precision@2cm"] > 0.85  # measured 0.88 (0.95 with two agreeing pairs always needed
    #                                                and a fixed trim reach, at recall@2cm 0.39)
    assert m["recall@2cm"] > 0.48  # measured 0.56 (draft: 2 partners)
    assert m["recall@5cm"] > 0.35
    mesh = trimesh.load(ws.scene_ply, process=False)
    assert mesh.visual.vertex_colors[:, :3].std() > 10  # coloured from the photos, not flat grey

    # resume: a second run skips every stage; a lost depth map is recomputed alone
    again = run_dense(ws, DenseRunConfig("draft", max_faces=100_000))
    # every stage run_dense chains up to DenseRunConfig.until (texture; the light stage comes after it)
    assert again.skipped == list(DENSE_STAGES[: DENSE_STAGES.index(DenseRunConfig.until) + 1])
    lost = sorted(ws.depth_dir.glob("*.npz"))[3]
    lost.unlink()
    res = run_depth(ws, dense_config_for_quality("draft"))
    assert res.computed == 1 and lost.exists()
    assert run.times["depth"] > 0
