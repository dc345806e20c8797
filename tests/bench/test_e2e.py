"""End-to-end on a small synthetic scene: reconstruct, track and composite through the real CLI, scored
against the scene's ground truth with asserted thresholds (the `make test` integration run)."""

import pytest

from occlusar.bench.jobs import Job, run_job


@pytest.mark.slow
def test_synthetic_pipeline_end_to_end(tmp_path):
    job = Job(
        "e2e",
        "synthetic",
        steps=["reconstruct", "track", "composite", "composite_baselines"],
        options={"seed": 1, "photos": 12, "frames": 30, "width": 480, "height": 360, "rgbd_noise": False},
    )
    r = run_job(job, tmp_path)
    steps = r["steps"]
    for s in ("synth", "reconstruct", "track", "composite", "composite_true_mesh", "composite_no_occlusion"):
        assert steps[s]["status"] == "ok", (s, steps[s])
    # SfM: every photo registered, cameras right after a similarity alignment
    assert r["sfm"]["registered"] == 12
    assert r["sfm"]["mean_reprojection_error_px"] < 1.0
    assert r["cameras"]["median_rotation_error_deg"] < 0.3
    assert r["cameras"]["median_center_error_rel"] < 0.01
    # tracking the video against the reconstruction, compared in the truth frame
    tr = r["tracking"]
    assert tr["frames"] == 30 and tr["lost"] <= 3
    assert tr["median_rotation_error_deg"] < 0.5
    assert tr["median_center_error_m"] < 0.02
    # occlusion with the true mesh and the tracked poses: masks match the truth, and ignoring
    # occlusion is clearly worse (the scene's virtual objects are 11-40 % hidden along the path)
    occ = r["occlusion"]
    assert occ["composite_true_mesh"]["pooled_iou"] > 0.9
    assert occ["composite_true_mesh"]["boundary_iou"] > 0.6
    assert occ["composite_no_occlusion"]["pooled_iou"] < occ["composite_true_mesh"]["pooled_iou"] - 0.1
    # the whole pipeline: reconstructed mesh (measured 0.69 F@2cm, 0.3 cm accuracy) as the occluder
    assert steps["composite"]["status"] == "ok", steps["composite"]
    assert r["mesh"]["fscore@2cm"] > 0.6 and r["mesh"]["accuracy_m"] < 0.01
    assert occ["composite"]["pooled_iou"] > 0.88
    assert occ["composite"]["pooled_iou"] > occ["composite_no_occlusion"]["pooled_iou"] + 0.15
