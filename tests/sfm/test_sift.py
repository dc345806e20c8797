"""OpenCV SIFT in the feature stage: keypoints where COLMAP's own extractor puts them (its pixel convention),
RootSIFT descriptors, the chunked extraction equal to the single one, and auto's choice by photo size."""

import sqlite3
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from occlusar.sfm import features as features_stage
from occlusar.sfm import sift
from occlusar.sfm.cameras import CameraInitConfig, run_camera_init
from occlusar.sfm.colmap_adapter import read_features
from occlusar.sfm.features import FeatureConfig, extractor_for, run_features
from occlusar.sfm.images import ImportConfig, run_image_import
from occlusar.workspace import Workspace

SAMPLE = Path(__file__).resolve().parents[2] / "data" / "sample_scene" / "photos"
TABLES = ("cameras", "images", "rigs", "rig_sensors", "frames", "frame_data", "pose_priors", "keypoints", "descriptors")


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    d = tmp_path_factory.mktemp("photos")
    for n in sorted(p.name for p in SAMPLE.glob("*.jpg"))[:4]:
        (d / n).write_bytes((SAMPLE / n).read_bytes())
    return d


def extracted(photos: Path, root: Path, extractor: str, **kw) -> Workspace:
    ws = Workspace(root)
    imp = run_image_import(ws, ImportConfig(str(photos), max_image_size=480))
    run_features(
        ws,
        FeatureConfig(max_num_features=2000, extractor=extractor),
        run_camera_init(ws, CameraInitConfig(), imp),
        **kw,
    )
    return ws


def tables(db: Path) -> dict[str, list]:
    con = sqlite3.connect(str(db))
    try:
        return {t: sorted(con.execute(f"SELECT * FROM {t}").fetchall()) for t in TABLES}
    finally:
        con.close()


@pytest.fixture(scope="module")
def opencv_ws(photos, tmp_path_factory):
    return extracted(photos, tmp_path_factory.mktemp("opencv") / "ws", "opencv")


def test_opencv_keypoints_sit_where_colmaps_do(photos, opencv_ws, tmp_path):
    colmap_ws = extracted(photos, tmp_path / "ws", "colmap")
    ours, theirs = read_features(opencv_ws.database_path), read_features(colmap_ws.database_path)
    assert opencv_ws.stage("features").stats["extractors"] == ["opencv"]
    assert sorted(ours) == sorted(theirs)
    for name, (kp, desc) in ours.items():
        assert 300 < len(kp) <= 2000 and desc.shape == (len(kp), 128) and desc.dtype == np.uint8
        dist, idx = cKDTree(theirs[name][0]).query(kp)
        near = dist < 0.5
        assert near.mean() > 0.6, name  # the same detector finds mostly the same locations
        # a half-pixel convention slip or the upsampled octave's quarter-pixel shift would show here
        assert np.abs(np.median(kp[near] - theirs[name][0][idx[near]], axis=0)).max() < 0.05, name


def test_rootsift_is_l1_root_scaled_like_colmaps():
    flat = sift.rootsift_u8(np.full((1, 128), 7.0))  # L1-normalised 1/128, root 0.0884, x512 = 45.25
    assert flat.dtype == np.uint8 and (flat == 45).all()
    peaked = sift.rootsift_u8(np.array([[3.0, 1.0] + [0.0] * 126]))  # roots 0.866 and 0.5: x512 clipped to 255
    assert peaked[0, 0] == 255 and peaked[0, 1] == 255 and peaked[0, 2:].max() == 0
    assert sift.detect(np.zeros((64, 64), np.uint8))[0].shape == (0, 4)


def test_local_chunks_equal_the_single_call(photos, opencv_ws, monkeypatch, tmp_path):
    monkeypatch.setattr(features_stage, "LOCAL_CHUNKED_FROM", 0)
    ws = extracted(photos, tmp_path / "ws", "opencv", chunk_images=3)
    assert ws.stage("features").stats["chunks_extracted"] == 2
    assert tables(ws.database_path) == tables(opencv_ws.database_path)


def test_auto_takes_opencv_from_a_megapixel():
    auto = FeatureConfig()
    assert extractor_for(auto, 1416, 1064) == "opencv" and extractor_for(auto, 640, 480) == "colmap"
    assert extractor_for(FeatureConfig(extractor="colmap"), 4000, 3000) == "colmap"
    with pytest.raises(ValueError):
        FeatureConfig(extractor="orb")


def test_an_unreadable_file_gives_no_features():
    kp, desc = sift.detect_file("/nonexistent.jpg")
    assert kp.shape == (0, 4) and desc.shape == (0, 128)
    img = cv2.GaussianBlur((np.random.default_rng(0).random((200, 200)) * 255).astype(np.uint8), (0, 0), 2)
    kp, desc = sift.detect(img)
    assert len(kp) > 10 and (kp[:, :2] > 0).all() and (kp[:, 2] > 0).all()
