"""The principal point decision: refined where a seeded synthetic model constrains it, kept where not."""

import numpy as np
import pytest

from occlusar.sfm import colmap_adapter as colmap
from occlusar.sfm.intrinsics_refine import (
    PrincipalPointRule,
    decide_error,
    decide_shift,
    refine_principal_point,
    summary_text,
    view_spread_deg,
)
from tests.sfm.synthetic_colmap import deregister_images, set_principal_point, synthetic_reconstruction

W, H, F = 1024, 768, 1280.0


def _model_started_at_centre(true_pp, seed=2, num_images=12):
    """Synthetic model with its true poses and points, the principal point moved to the image centre."""
    rec = synthetic_reconstruction(
        num_images, 400, [F, true_pp[0], true_pp[1], 0.0], seed=seed, pixel_noise=0.5, width=W, height=H
    )
    set_principal_point(rec)
    return rec


def _pp(rec):
    return colmap.camera_views(rec)[1]["principal_point"]


def test_offset_principal_point_is_found_and_kept():
    true_pp = (540.0, 370.0)  # (+28, -14) px from the centre
    rec = _model_started_at_centre(true_pp)
    res = refine_principal_point(rec, "auto")
    assert res.stats["refined"], res.stats["reason"]
    assert np.abs(_pp(res.reconstruction) - true_pp).max() < 3.0
    assert np.allclose(_pp(rec), (W / 2, H / 2))  # the input model is not changed
    cam = res.stats["cameras"]["1"]
    assert cam["significance"] > 10 and cam["sigma_px"] < 2.0
    assert res.stats["error_free_px"] < res.stats["error_fixed_px"]
    assert summary_text(res.stats).startswith("refined (+2")
    assert res.fixed.mean_reprojection_error_px == res.stats["error_fixed_px"]  # handed on with the result


def test_centred_principal_point_stays_at_the_centre():
    rec = _model_started_at_centre((W / 2, H / 2))
    res = refine_principal_point(rec, "auto")
    assert not res.stats["refined"]
    assert "within noise" in res.stats["reason"]
    assert res.reconstruction is rec and np.allclose(_pp(rec), (W / 2, H / 2))
    assert summary_text(res.stats).startswith("kept at centre (shift")
    assert res.fixed is None  # rejected on the shift: no adjustment with the point held


def test_on_refines_and_off_does_nothing():
    rec = _model_started_at_centre((W / 2, H / 2))
    on = refine_principal_point(rec, "on")
    assert on.stats["refined"] and on.reconstruction is not rec and "auto would keep it" in on.stats["reason"]
    off = refine_principal_point(rec, "off")
    assert off.reconstruction is rec and not off.stats["refined"] and off.stats["cameras"] == {}
    with pytest.raises(ValueError):
        refine_principal_point(rec, "always")


def test_too_few_photos_cost_no_adjustment():
    rec = _model_started_at_centre((540.0, 370.0), num_images=5)
    res = refine_principal_point(rec, "auto")
    assert not res.stats["refined"] and res.stats["reason"] == "5 photos, fewer than 8"
    assert "error_free_px" not in res.stats  # rejected before any bundle adjustment


def test_view_spread():
    # optical axes fanned over +-20 deg about z: a facade seen from one side
    a = np.radians(np.linspace(-20, 20, 11))
    fan = np.stack([np.sin(a), np.zeros_like(a), np.cos(a)], 1)
    assert 25 < view_spread_deg(fan) < 40
    # a ring looking inward
    b = np.radians(np.arange(0, 360, 30))
    ring = np.stack([-np.cos(b), -np.sin(b), np.zeros_like(b)], 1)
    assert view_spread_deg(ring) > 150
    assert view_spread_deg(ring[:1]) == 0.0


def _figures(**kw):
    f = {
        "shift_px": [12.0, -5.0],
        "diagonal_px": 800.0,
        "num_images": 16,
        "view_spread_deg": 150.0,
        "sigma_px": 1.5,
        "significance": 8.0,
    }
    f.update(kw)
    return f


@pytest.mark.parametrize(
    "change, reason",
    [
        ({}, None),
        ({"num_images": 6}, "6 photos"),
        ({"view_spread_deg": 35.0}, "viewing directions span 35 deg"),
        ({"shift_px": [60.0, 0.0], "significance": 40.0}, "implausible"),
        ({"sigma_px": 6.0}, "uncertain"),
        ({"sigma_px": None, "significance": None}, "could not be estimated"),
        ({"significance": 2.0}, "within noise"),
    ],
)
def test_decision_on_figures(change, reason):
    why = decide_shift(_figures(**change), PrincipalPointRule())
    assert (why is None) if reason is None else (reason in why)


def test_error_must_drop():
    rule = PrincipalPointRule()
    assert decide_error(0.210, 0.200, rule) is None
    assert "does not drop" in decide_error(0.210, 0.2095, rule)


def test_a_model_with_an_unregistered_photo():
    # the mapper's model keeps photos it could not register, without a pose; the covariance must cope
    rec = _model_started_at_centre((540.0, 370.0), num_images=13)
    deregister_images(rec, [1])  # synthetic image ids are 1..n
    assert colmap.camera_views(rec)[1]["num_images"] == 12
    res = refine_principal_point(rec, "auto")
    assert res.stats["refined"], res.stats["reason"]
    assert np.abs(_pp(res.reconstruction) - (540.0, 370.0)).max() < 3.0
    assert colmap.camera_views(res.reconstruction)[1]["num_images"] == 12
