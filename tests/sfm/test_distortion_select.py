"""The distortion decision: a term within the noise dropped, a lens's term kept untouched."""

import numpy as np
import pycolmap
import pytest

from occlusar.sfm import colmap_adapter as colmap
from occlusar.sfm.distortion_select import (
    DistortionRule,
    border_shift_px,
    decide,
    select_distortion,
    summary_text,
)
from tests.sfm.synthetic_colmap import synthetic_reconstruction

W, H, F = 1024, 768, 1280.0


def _model(true_k1, start_k1=None, seed=3):
    """Synthetic model (true poses and points, 0.5 px keypoint noise); the camera's k1 then set to `start_k1`
    (as a mapper that fitted a term to the noise would leave it)."""
    rec = synthetic_reconstruction(10, 300, [F, W / 2, H / 2, true_k1], seed=seed, pixel_noise=0.5, width=W, height=H)
    if start_k1 is not None:
        cam = rec.cameras[1]
        cam.params = [F, W / 2, H / 2, start_k1]
    return rec


def _k1(rec):
    return float(rec.cameras[1].params[3])


def test_border_shift():
    cam = pycolmap.Camera.create_from_model_id(1, pycolmap.CameraModelId.SIMPLE_RADIAL, F, W, H)
    assert border_shift_px(cam) < 1e-9
    cam.params = [F, W / 2, H / 2, -0.01]
    r = 0.5 * np.hypot(W, H) / F  # the corner's normalised radius
    assert border_shift_px(cam) == pytest.approx(F * 0.01 * r**3, rel=0.03)


def test_a_term_fitted_to_distortion_free_photos_is_dropped():
    rec = _model(0.0, start_k1=0.002)  # 0.3 px at the corners, under the noise
    res = select_distortion(rec, "auto")
    assert not res.stats["kept"], res.stats["reason"]
    assert "under 0.5%" in res.stats["reason"]
    assert _k1(res.reconstruction) == 0.0 and _k1(rec) == 0.002  # the input model is not changed
    assert res.stats["error_zero_px"] <= res.stats["error_free_px"] * 1.005
    assert res.stats["cameras"]["1"]["border_shift_px"] < res.stats["sigma0_px"]
    assert summary_text(res.stats).startswith("held at 0 (fitted +0.002")


def test_a_term_over_the_noise_on_distortion_free_photos_goes_to_the_adjustments():
    # 0.8 px at the corners, 1-3 x the noise: the size alone would keep it, the adjustments drop it
    rec = _model(0.0, start_k1=0.005)
    shift, sigma0 = border_shift_px(rec.cameras[1]), select_distortion(rec, "auto").stats["sigma0_px"]
    assert sigma0 < shift < 3 * sigma0
    old = select_distortion(rec, "auto", rule=DistortionRule(max_shift_sigma=1.0))
    assert old.stats["kept"] and "error_free_px" not in old.stats
    res = select_distortion(rec, "auto")
    assert not res.stats["kept"] and "under 0.5%" in res.stats["reason"], res.stats["reason"]
    assert _k1(res.reconstruction) == 0.0


def test_a_lens_term_is_kept_without_an_adjustment():
    rec = _model(-0.05)  # about 8 px at the corners
    res = select_distortion(rec, "auto")
    assert res.stats["kept"] and res.reconstruction is rec
    assert "error_free_px" not in res.stats  # decided on the border shift alone
    assert res.stats["cameras"]["1"]["border_shift_px"] > 5.0
    assert summary_text(res.stats) == "kept (-0.05)"


def test_a_term_that_explains_the_observations_is_kept():
    # within the noise by the border test, but the rule asks the adjustment for an error drop it gives
    rec = _model(-0.05)
    res = select_distortion(rec, "auto", rule=DistortionRule(max_shift_sigma=100.0, min_error_drop=0.001))
    assert res.stats["kept"] and res.reconstruction is rec, res.stats["reason"]
    assert res.stats["error_free_px"] < res.stats["error_zero_px"] * 0.999


def test_modes():
    rec = _model(-0.05)
    on = select_distortion(rec, "on")
    assert on.reconstruction is rec and on.stats["kept"]
    off = select_distortion(rec, "off")
    assert not off.stats["kept"] and _k1(off.reconstruction) == 0.0 and _k1(rec) == -0.05
    with pytest.raises(ValueError):
        select_distortion(rec, "always")


def test_decide():
    rule = DistortionRule()
    assert decide(0.50, 0.60, rule) is None
    assert "under 0.5%" in decide(0.599, 0.600, rule)


def test_an_adjustment_already_made_with_free_terms_is_not_made_again(monkeypatch):
    # the mapping stage hands on the principal point test's adjustment with the point held: the same call
    rec = _model(0.0, start_k1=0.005)  # reaches both adjustments
    fit = colmap.global_bundle_adjustment(rec, refine_principal_point=False)
    calls = []
    real = colmap.global_bundle_adjustment
    monkeypatch.setattr(colmap, "global_bundle_adjustment", lambda *a, **k: calls.append(k) or real(*a, **k))
    again = select_distortion(rec, "auto")
    assert len(calls) == 2
    calls.clear()
    reused = select_distortion(rec, "auto", free_fit=fit)
    assert [k.get("zero_extra_params") for k in calls] == [True]  # only the adjustment with the terms at 0
    assert reused.stats == again.stats and not reused.stats["kept"]  # on one thread: the same figures
    assert _k1(reused.reconstruction) == 0.0
