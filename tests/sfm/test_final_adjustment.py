"""The final adjustment: a soft-L1 loss at the noise's scale, so a heavy tail of residuals does not pull the focal."""

import numpy as np
import pytest

from occlusar.sfm import colmap_adapter as colmap
from occlusar.sfm.intrinsics_refine import final_adjustment
from tests.sfm.synthetic_colmap import synthetic_reconstruction

W, H, F = 1024, 768, 1280.0


def _model_with_tail(seed=5):
    """Synthetic model (true poses and points, 0.3 px keypoint noise), then one observation in six moved by
    1-3 px away from the image centre (a tail that favours a longer focal), and the focal set 0.2 % long."""
    rec = synthetic_reconstruction(10, 300, [F, W / 2, H / 2, 0.0], seed=seed, pixel_noise=0.3, width=W, height=H)
    rng = np.random.default_rng(seed)
    for iid in rec.reg_image_ids():
        im = rec.images[iid]
        for p in im.points2D:
            if p.has_point3D() and rng.random() < 1 / 6:
                d = np.asarray(p.xy, float) - [W / 2, H / 2]
                p.xy = np.asarray(p.xy, float) + d / (np.linalg.norm(d) + 1e-9) * rng.uniform(1.0, 3.0)
    rec.cameras[1].params = [F * 1.002, W / 2, H / 2, 0.0]
    rec.update_point_3d_errors()  # as the mapper leaves them: the errors of the model as it is
    return rec


def test_the_noise_scaled_loss_follows_the_bulk_not_the_tail():
    rec = _model_with_tail()
    res = final_adjustment(rec, 1.0, zero_extra_params=True)
    assert res.stats["reason"] is None and res.reconstruction is not rec
    assert rec.cameras[1].params[0] == pytest.approx(F * 1.002)  # the input is not changed
    assert 0.2 < res.stats["loss_scale_px"] < 1.0  # about the noise of one coordinate, not 1 px
    wide = colmap.global_bundle_adjustment(rec, False, loss_scale_px=1.0, zero_extra_params=True).reconstruction
    err_final = abs(res.reconstruction.cameras[1].params[0] / F - 1)
    err_wide = abs(wide.cameras[1].params[0] / F - 1)
    assert err_final < err_wide - 2e-4, (err_final, err_wide)  # 0.17 % against 0.21 % here
    assert res.stats["focal_after"]["1"] == pytest.approx(res.reconstruction.cameras[1].params[0])
    assert res.stats["error_px"] < res.stats["error_before_px"]


def test_off_returns_the_input():
    rec = _model_with_tail()
    res = final_adjustment(rec, 0.0)
    assert res.reconstruction is rec and res.stats["reason"] == "off" and res.stats["loss_scale_px"] is None


@pytest.mark.parametrize("free_focal", [True, False])
def test_mapping_runs_it_unless_the_focal_is_held(tmp_path, free_focal):
    from occlusar.sfm.mapping import MappingConfig, run_mapping
    from tests.sfm.test_mapping_synthetic import _workspace_with_db

    ws, _, names = _workspace_with_db(tmp_path, num_images=6, seed=3, noise=0.5)
    cfg = MappingConfig(num_threads=1, refine_focal_length=free_focal)
    res = run_mapping(ws, cfg, {n: 100 for n in names}, {n: 5 for n in names})
    fa = res.stats["final_adjustment"]
    if free_focal:  # 0.5 px of noise: a loss scale about 0.5 px, and the model written is the adjusted one
        assert fa["reason"] is None and 0.3 < fa["loss_scale_px"] < 0.7, fa
        assert res.stats["mean_reprojection_error_px"] == pytest.approx(fa["error_px"], abs=1e-6)
    else:  # given intrinsics keep their focal: no adjustment
        assert fa["reason"] == "off" and fa["loss_scale_px"] is None
