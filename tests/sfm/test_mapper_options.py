"""The incremental mapper's options as the adapter sets them: global adjustments at GLOBAL_BA_GROWTH, and a
synthetic set of twelve views still recovered with them."""

import pycolmap
import pytest

from occlusar.geometry import invert
from occlusar.sfm import colmap_adapter
from occlusar.sfm.colmap_adapter import GLOBAL_BA_GROWTH, read_model
from occlusar.sfm.evaluate import evaluate_against_truth
from occlusar.sfm.mapping import MappingConfig, run_mapping
from occlusar.workspace import Workspace
from tests.sfm.synthetic_colmap import synthetic_scene


class _Captured(Exception):
    pass


def test_global_adjustment_growth_reaches_the_mapper(tmp_path, monkeypatch):
    seen = {}

    def capture(database_path, image_path, output_path, options, **kwargs):
        seen["options"] = options
        raise _Captured

    monkeypatch.setattr(pycolmap, "incremental_mapping", capture)
    with pytest.raises(_Captured):
        colmap_adapter.incremental_mapping(tmp_path / "db", tmp_path, tmp_path / "out", MappingConfig())
    opts = seen["options"]
    assert GLOBAL_BA_GROWTH > 1.1  # fewer global adjustments than COLMAP's default on a small set
    assert opts.ba_global_frames_ratio == pytest.approx(GLOBAL_BA_GROWTH)
    assert opts.ba_global_points_ratio == pytest.approx(GLOBAL_BA_GROWTH)
    assert opts.ba_min_num_residuals_for_cpu_multi_threading == colmap_adapter.BA_THREADS_FROM_RESIDUALS
    # COLMAP's 0 runs each global adjustment to its gradient tolerance or iteration cap
    assert opts.ba_global_function_tolerance == colmap_adapter.GLOBAL_BA_FUNCTION_TOLERANCE > 0


def test_twelve_views_recovered_with_fewer_global_adjustments(tmp_path):
    ws = Workspace(tmp_path / "ws")
    truth = synthetic_scene(ws.database_path, 12, 300, seed=11, pixel_noise=0.5)
    ws.images_dir.mkdir()
    with ws.run_stage("verification", {}, {}):  # stands in for the upstream stages
        pass
    names = sorted(im.name for im in truth.images.values())
    res = run_mapping(ws, MappingConfig(num_threads=1), {n: 100 for n in names}, {n: 11 for n in names})
    assert res.stats["num_registered"] == 12
    assert res.stats["mean_reprojection_error_px"] < 1.0
    ev = evaluate_against_truth(
        read_model(ws.sparse_dir), {im.name: invert(im.cam_from_world) for im in truth.images.values()}
    )
    assert ev["rotation_deg_max"] < 0.2
    assert ev["centre_err_rel_median"] < 0.01
