import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occlusar.dense.undistort import upstream_fingerprint
from occlusar.errors import InputError, StageFailed
from occlusar.geometry import camera_center, invert, se3
from occlusar.sfm.align import AlignConfig, read_reference_centres, run_alignment, similarity_to_reference
from occlusar.sfm.colmap_adapter import read_model, write_model
from occlusar.sfm.model import CameraModel, ImageModel, SparseModel
from occlusar.workspace import Workspace


def _model(rng, n=5):
    cams = {1: CameraModel(1, "PINHOLE", 640, 480, np.array([500.0, 500, 320, 240]))}
    ims = {}
    for i in range(1, n + 1):
        T = se3(Rotation.random(random_state=i).as_matrix(), rng.normal(size=3))
        ims[i] = ImageModel(i, f"p{i}.jpg", 1, T, np.zeros((0, 2)), np.zeros(0, np.int64))
    pts = rng.normal(size=(10, 3))
    return SparseModel(cams, ims, np.arange(1, 11), pts, np.zeros((10, 3), np.uint8), np.zeros(10))


def test_alignment_moves_model_into_reference_frame(tmp_path):
    rng = np.random.default_rng(0)
    model = _model(rng)
    ws = Workspace(tmp_path / "ws")
    write_model(model, ws.sparse_dir)
    t0 = ws.begin("mapping", {}, {})
    ws.finish("mapping", t0, {"sparse": ws.sparse_dir})
    s, R, t = 2.0, Rotation.from_euler("xyz", [20, -40, 90], degrees=True).as_matrix(), np.array([1.0, 2, 3])
    ref = {im.name: (se3(np.eye(3), s * R @ im.center + t)).tolist() for im in model.images.values()}
    (tmp_path / "ref.json").write_text(json.dumps(ref))
    before = upstream_fingerprint(ws)
    res = run_alignment(ws, AlignConfig(str(tmp_path / "ref.json")))
    assert upstream_fingerprint(ws) != before  # dense stages redo their work in the aligned frame
    assert res.num_used == 5 and abs(res.scale - 2.0) < 1e-9 and res.rmse < 1e-9
    aligned = read_model(ws.sparse_dir)
    for iid, im in aligned.images.items():
        assert np.allclose(im.center, s * R @ model.images[iid].center + t, atol=1e-9)
        # orientation follows the rotation: new cam_from_world rotation = old one times R^T
        assert np.allclose(im.cam_from_world[:3, :3], model.images[iid].cam_from_world[:3, :3] @ R.T, atol=1e-9)
    assert np.allclose(aligned.points_xyz, s * model.points_xyz @ R.T + t, atol=1e-9)
    assert run_alignment(ws, AlignConfig(str(tmp_path / "ref.json"))).skipped_stage


def test_reference_text_format_and_errors(tmp_path):
    p = tmp_path / "ref.txt"
    p.write_text("# name x y z\na.jpg 1 2 3\nb.jpg 4 5 6\n")
    assert np.allclose(read_reference_centres(p)["b.jpg"], [4, 5, 6])
    p.write_text("a.jpg 1 2\n")
    with pytest.raises(InputError, match="expected 'name x y z'"):
        read_reference_centres(p)
    with pytest.raises(StageFailed, match="at least 3"):
        similarity_to_reference({"a.jpg": np.zeros(3)}, {"a.jpg": np.zeros(3)})
