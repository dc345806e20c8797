"""Control points in the bundle adjustment (sfm/gcp_bundle.py) on pycolmap's seeded synthetic scenes."""

import numpy as np
import pycolmap
import pytest

from occlusar.sfm import colmap_adapter as colmap
from occlusar.sfm.gcp_bundle import adjust_with_control, leave_one_out
from tests.sfm.synthetic_colmap import synthetic_reconstruction

F = 900.0


def _scene(tmp_path, focal_error: float):
    """(truth, ground points {name: (3,)}, measures {photo: {name: uv}}, src_dir): the truth in its own frame
    (the ground frame), and a model of it whose focal length is `focal_error` off, adjusted without it
    (poses and points take up the error, as SfM's do) and put back roughly in the ground frame."""
    truth = synthetic_reconstruction(6, 300, [F, 512, 384, 0.0], seed=3, pixel_noise=0.2)
    rng = np.random.default_rng(0)
    ids = sorted(truth.points3D)
    names = [f"G{i}" for i in range(6)]
    points = {n: np.array(truth.points3D[pid].xyz) for n, pid in zip(names, rng.choice(ids, 6, replace=False))}
    measures = {}
    for im in truth.images.values():
        cam = truth.cameras[im.camera_id]
        for n, X in points.items():
            uv = cam.img_from_cam((im.cam_from_world() * X)[None])[0]
            if 0 <= uv[0] < cam.width and 0 <= uv[1] < cam.height:
                measures.setdefault(im.name, {})[n] = uv + rng.normal(0, 0.3, 2)
    wrong = pycolmap.Reconstruction(truth)
    for cam in wrong.cameras.values():
        cam.params = [cam.params[0] * (1 + focal_error), *list(cam.params)[1:]]
    cfg = pycolmap.BundleAdjustmentConfig()
    for iid in wrong.reg_image_ids():
        cfg.add_image(iid)
    cfg.fix_gauge(pycolmap.BundleAdjustmentGauge.THREE_POINTS)
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = False
    opts.refine_extra_params = False
    opts.print_summary = False
    pycolmap.create_default_bundle_adjuster(opts, cfg, wrong).solve()
    # slightly off the ground frame, as a similarity fitted to the control points leaves it
    wrong.transform(pycolmap.Sim3d(1.01, pycolmap.Rotation3d(np.array([0.0, 0.01, 0.0])), np.array([0.02, 0, 0])))
    src = tmp_path / "src"
    src.mkdir()
    wrong.write(str(src))
    return truth, points, measures, src


def _centre_errors(model, truth) -> np.ndarray:
    return np.array(
        [np.linalg.norm(model.image_by_name(im.name).center - im.projection_center()) for im in truth.images.values()]
    )


def test_control_points_pull_cameras_and_focal_to_the_ground(tmp_path):
    truth, points, measures, src = _scene(tmp_path, focal_error=0.05)
    spread = np.ptp(np.array([im.projection_center() for im in truth.images.values()]), axis=0).max()
    before = _centre_errors(colmap.read_model(src, points=False), truth)
    fit = adjust_with_control(src, tmp_path / "out", points, measures, sorted(points))
    model = colmap.read_model(tmp_path / "out")
    after = _centre_errors(model, truth)
    assert fit.usable and fit.cameras[1]["model_after"] == "RADIAL"
    assert abs(model.cameras[1].params[0] / F - 1) < 0.005, model.cameras[1].params
    assert before.max() > 0.005 * spread and after.max() < 0.002 * spread, (before, after, spread)
    assert fit.rms < 0.002 * spread and set(fit.residuals) == set(points)
    # the measures were observations only: the written model has the mapper's points and keypoints, no more
    src_model = colmap.read_model(src)
    assert np.array_equal(model.point_ids, src_model.point_ids)
    for im in src_model.images.values():
        assert len(model.image_by_name(im.name).keypoints) == len(im.keypoints)


def test_leave_one_out_residuals_are_held_out(tmp_path):
    truth, points, measures, src = _scene(tmp_path, focal_error=0.0)
    spread = np.ptp(np.array([im.projection_center() for im in truth.images.values()]), axis=0).max()
    loo = leave_one_out(src, points, measures, sorted(points))
    assert set(loo) == set(points) and max(loo.values()) < 0.005 * spread, loo
    # a point moved 5 % of the spread is caught when held out
    moved = {**points, "G0": points["G0"] + [0.05 * spread, 0, 0]}
    loo = leave_one_out(src, moved, measures, sorted(points))
    assert loo["G0"] == pytest.approx(0.05 * spread, rel=0.3)
    assert leave_one_out(src, points, measures, ["G0", "G1", "G2"]) == {}
