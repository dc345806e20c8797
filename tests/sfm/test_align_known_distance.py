"""A known distance scales the scene frame found by any alignment mode; without one the stage's record (and so
every later stage's fingerprint) is what it was before the option existed."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occlusar.errors import InputError
from occlusar.geometry import se3
from occlusar.sfm.align import (
    AlignConfig,
    SceneFrame,
    read_scene_frame,
    recorded_align_config,
    run_alignment,
    with_known_distance,
)
from occlusar.sfm.colmap_adapter import read_model, write_model
from occlusar.sfm.model import CameraModel, ImageModel, SparseModel
from occlusar.workspace import Workspace, digest


def _workspace(tmp_path):
    rng = np.random.default_rng(3)
    cams = {1: CameraModel(1, "PINHOLE", 640, 480, np.array([500.0, 500, 320, 240]))}
    ims = {
        i: ImageModel(
            i,
            f"p{i}.jpg",
            1,
            se3(Rotation.random(random_state=i).as_matrix(), rng.normal(size=3)),
            np.zeros((0, 2)),
            np.zeros(0, np.int64),
        )
        for i in range(1, 5)
    }
    model = SparseModel(
        cams, ims, np.arange(1, 11), rng.normal(size=(10, 3)), np.zeros((10, 3), np.uint8), np.zeros(10)
    )
    ws = Workspace(tmp_path / "ws")
    write_model(model, ws.sparse_dir)
    with ws.run_stage("mapping", {}, {}) as st:
        st.outputs = {"sparse": ws.sparse_dir}
    return ws, model


def test_the_two_points_end_up_that_far_apart_and_the_origin_stays():
    T = se3(Rotation.from_euler("z", 30, degrees=True).as_matrix() * 0.5, [1.0, 2.0, 0.0])
    frame = SceneFrame(T, 0.5, "auto", {"units": "reconstruction units"})
    a, b = np.array([0.0, 0.0, 0.0]), np.array([3.0, 4.0, 0.0])  # 5 SfM units = 2.5 scene units
    out = with_known_distance(frame, (*a, *b, 1.25))
    A, B = ((out.scene_from_sfm @ np.r_[p, 1.0])[:3] for p in (a, b))
    assert abs(np.linalg.norm(A - B) - 1.25) < 1e-12
    assert abs(out.scale - 0.5 * 0.5) < 1e-12 and out.source == "auto"
    assert out.stats["units"] == "metres" and out.stats["scale_source"] == "known distance"
    np.testing.assert_allclose(out.scene_from_sfm[:3, :3] / out.scale, T[:3, :3] / 0.5, atol=1e-12)  # same axes
    with pytest.raises(InputError, match="same point"):
        with_known_distance(frame, (*a, *a, 1.0))
    with pytest.raises(InputError, match="positive distance"):
        with_known_distance(frame, (*a, *b, -1.0))


def test_the_alignment_stage_applies_and_records_it(tmp_path):
    ws, model = _workspace(tmp_path)
    plain = run_alignment(ws, AlignConfig("none"))
    record = ws.stage("alignment")
    assert "known_distance" not in record.config  # workspaces aligned before the option keep their hash
    assert record.fingerprint == digest(
        {
            "config": {
                "mode": "none",
                "reference": None,
                "min_images": 3,
                "marker_size": 0.0,
                "marker_dict": "4x4_50",
                "gcp": None,
                "gcp_pixels": None,
            },
            "inputs": record.inputs,
        }
    )
    a, b = model.points_xyz[0], model.points_xyz[1]
    d = float(np.linalg.norm(a - b))
    res = run_alignment(ws, AlignConfig("none", known_distance=(*a, *b, 2.0)))
    assert not res.skipped and abs(res.scale - 2.0 / d) < 1e-9 and plain.scale == 1.0
    aligned = read_model(ws.sparse_scene_dir)
    for iid, im in aligned.images.items():
        np.testing.assert_allclose(im.center, model.images[iid].center * 2.0 / d, atol=1e-9)
    frame = json.loads(ws.scene_frame_path.read_text())
    assert frame["stats"]["units"] == "metres" and read_scene_frame(ws).scale == res.scale
    assert recorded_align_config(ws).known_distance == (*map(float, a), *map(float, b), 2.0)
    again = run_alignment(ws, recorded_align_config(ws))
    assert again.skipped
