import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occlusar.dense.undistort import upstream_fingerprint
from occlusar.errors import InputError, StageFailed
from occlusar.geometry import se3
from occlusar.sfm.align import (
    AlignConfig,
    read_reference_centres,
    run_alignment,
    similarity_matrix,
    similarity_to_reference,
    split_similarity,
)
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
    with ws.run_stage("mapping", {}, {}) as st:
        st.outputs = {"sparse": ws.sparse_dir}
    s, R, t = 2.0, Rotation.from_euler("xyz", [20, -40, 90], degrees=True).as_matrix(), np.array([1.0, 2, 3])
    ref = {im.name: (se3(np.eye(3), s * R @ im.center + t)).tolist() for im in model.images.values()}
    (tmp_path / "ref.json").write_text(json.dumps(ref))
    plain = run_alignment(ws, AlignConfig("none"))
    assert plain.frame.source == "none" and np.allclose(plain.frame.scene_from_sfm, np.eye(4))
    before = upstream_fingerprint(ws)
    res = run_alignment(ws, AlignConfig("align-to", str(tmp_path / "ref.json")))
    assert upstream_fingerprint(ws) != before  # dense stages redo their work in the aligned frame
    assert res.num_used == 5 and abs(res.scale - 2.0) < 1e-9 and res.rmse < 1e-9
    assert res.sparse_dir == ws.sparse_scene_dir == ws.scene_model_dir
    frame = json.loads(ws.scene_frame_path.read_text())
    assert frame["source"] == "align-to" and np.allclose(frame["scene_from_sfm"], similarity_matrix(s, R, t))
    assert read_model(ws.sparse_dir).images[1].name == "p1.jpg"
    assert np.allclose(read_model(ws.sparse_dir).points_xyz, model.points_xyz)  # the mapped model is untouched
    aligned = read_model(res.sparse_dir)
    for iid, im in aligned.images.items():
        assert np.allclose(im.center, s * R @ model.images[iid].center + t, atol=1e-9)
        # orientation follows the rotation: new cam_from_world rotation = old one times R^T
        assert np.allclose(im.cam_from_world[:3, :3], model.images[iid].cam_from_world[:3, :3] @ R.T, atol=1e-9)
    assert np.allclose(aligned.points_xyz, s * model.points_xyz @ R.T + t, atol=1e-9)
    again = run_alignment(ws, AlignConfig("align-to", str(tmp_path / "ref.json")))
    assert again.skipped and again.num_used == 5 and np.allclose(again.frame.scene_from_sfm, res.frame.scene_from_sfm)


def test_reference_text_format_and_errors(tmp_path):
    p = tmp_path / "ref.txt"
    p.write_text("# name x y z\na.jpg 1 2 3\nb.jpg 4 5 6\n")
    assert np.allclose(read_reference_centres(p)["b.jpg"], [4, 5, 6])
    p.write_text("a.jpg 1 2\n")
    with pytest.raises(InputError, match="expected 'name x y z'"):
        read_reference_centres(p)
    with pytest.raises(StageFailed, match="at least 3"):
        similarity_to_reference({"a.jpg": np.zeros(3)}, {"a.jpg": np.zeros(3)})


def test_similarity_matrix_round_trip():
    R = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()
    s, R2, t = split_similarity(similarity_matrix(2.5, R, np.array([1.0, -2, 3])))
    assert abs(s - 2.5) < 1e-12 and np.allclose(R2, R) and np.allclose(t, [1, -2, 3])


def _centres(sparse_dir):
    return {im.name: im.center for im in read_model(sparse_dir).images.values()}


@pytest.mark.slow
def test_run_without_align_to_after_one_with_it_uses_the_mapped_model(tmp_path):
    """The mapped and the aligned model are kept apart: dropping --align-to gives SfM's frame back."""
    from dataclasses import replace

    from occlusar.sfm.pipeline import SfmConfig, run_sfm
    from occlusar.synth.generate import SynthConfig, generate_scene

    scene = generate_scene(
        tmp_path / "scene",
        SynthConfig(
            n_photos=8,
            n_frames=1,
            rgbd=False,
            video_frames=False,
            photo_width=400,
            photo_height=300,
            texture_px=512,
            truth_depth=False,
        ),
    )
    ws = Workspace(tmp_path / "ws")
    cfg = SfmConfig(str(scene.root / "photos"), num_threads=1)
    mapped = _centres(run_sfm(ws, cfg).sparse_dir)
    ref = scene.root / "truth" / "photos_world_from_cam.json"
    aligned = run_sfm(ws, replace(cfg, align_to=str(ref)))
    truth = read_reference_centres(ref)
    assert all(np.linalg.norm(c - truth[n]) < 0.05 for n, c in _centres(aligned.sparse_dir).items())
    again = run_sfm(ws, cfg)
    assert "mapping" in again.skipped_stages
    now = _centres(again.sparse_dir)
    assert now.keys() == mapped.keys()
    assert all(np.allclose(now[n], mapped[n], atol=1e-9) for n in mapped)


def test_workspace_aligned_in_place_by_an_older_version_is_mapped_again(tmp_path):
    from occlusar.sfm.pipeline import aligned_in_place

    ws = Workspace(tmp_path)
    ws.sparse_dir.mkdir()
    for stage, outputs in (("mapping", {"sparse": ws.sparse_dir}), ("alignment", {"sparse": ws.sparse_dir})):
        with ws.run_stage(stage, {}, {}) as st:
            st.outputs = outputs
    assert aligned_in_place(ws)
    with ws.run_stage("alignment", {"mode": "none"}, {}) as st:
        st.outputs = {"sparse": ws.sparse_dir.parent / "sparse_scene"}
        (ws.root / "sparse_scene").mkdir()
    assert not aligned_in_place(ws)
