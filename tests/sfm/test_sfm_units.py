"""Pure helpers of the SfM stages: pair schemes, matcher choice, camera grouping, failure reasons."""

import pytest

from occlusar.camera import OPENCV, parse_intrinsics
from occlusar.errors import InputError
from occlusar.sfm.cameras import CameraInitConfig, group_cameras
from occlusar.sfm.images import ImageInfo
from occlusar.sfm.mapping import unregistered_reasons
from occlusar.sfm.matching import EXHAUSTIVE_MAX_IMAGES, choose_matcher, sequential_pairs
from occlusar.sfm.verification import neighbour_counts


def _info(name, make="KODAK", model="Z612", focal_mm=5.85, w=1416, h=1064, focal_px=1432.0):
    return ImageInfo(name, f"/x/{name}", w, h, 2 * w, 2 * h, 0.5, make, model, focal_mm, focal_px)


def test_sequential_pairs_are_subquadratic_unique_and_close_the_ring():
    names = [f"{i:04d}.jpg" for i in range(1000)]
    pairs = sequential_pairs(names, window=10)
    assert len(set(pairs)) == len(pairs)
    assert all(a < b for a, b in pairs)
    assert len(pairs) < 20 * 1000  # window 10 + ~10 powers of two per photo, vs 499500 exhaustive
    assert ("0000.jpg", "0999.jpg") in pairs  # cyclic: the ring closes
    assert ("0000.jpg", "0512.jpg") in pairs  # long-range loop pair
    assert ("0000.jpg", "0011.jpg") not in pairs  # 11 apart: neither window nor a power of two
    small = sequential_pairs(["a", "b", "c"], window=10)
    assert sorted(small) == [("a", "b"), ("a", "c"), ("b", "c")]


def test_choose_matcher():
    assert choose_matcher("auto", 11) == "exhaustive"
    assert choose_matcher("auto", EXHAUSTIVE_MAX_IMAGES + 1) == "retrieval"
    assert choose_matcher("sequential", 5) == "sequential"
    with pytest.raises(InputError, match="unknown matcher"):
        choose_matcher("vocab", 5)


def test_one_camera_per_device_and_zoom():
    ims = [_info("a.jpg"), _info("b.jpg"), _info("c.jpg", model="Other"), _info("d.jpg", focal_mm=12.0)]
    groups = group_cameras(ims, CameraInitConfig())
    assert sorted(len(g.images) for g in groups) == [1, 1, 2]
    main = next(g for g in groups if len(g.images) == 2)
    assert main.prior_focal and main.params == (1432.0, 708.0, 532.0, 0.0)
    assert main.device == "KODAK Z612"
    assert len(group_cameras(ims, CameraInitConfig(camera_mode="single"))) == 1
    assert len(group_cameras(ims, CameraInitConfig(camera_mode="per_image"))) == 4


def test_camera_without_exif_gets_the_default_guess_unmarked():
    (g,) = group_cameras(
        [_info("a.png", "", "", None, 640, 480, None), _info("b.png", "", "", None, 640, 480, None)],
        CameraInitConfig(camera_model="PINHOLE"),
    )
    assert not g.prior_focal and g.params == (768.0, 768.0, 320.0, 240.0)


def test_camera_options_are_checked():
    with pytest.raises(InputError, match="unknown camera model"):
        group_cameras([_info("a.jpg")], CameraInitConfig(camera_model="FISHEYE9"))
    mixed = [_info("a.jpg"), _info("b.jpg", w=800, h=600)]
    with pytest.raises(InputError, match="one size"):
        group_cameras(mixed, CameraInitConfig(camera_mode="single"))


def test_unregistered_reasons():
    names = ["a", "b", "c", "d", "e"]
    nb = neighbour_counts(names, [("a", "b", 50), ("a", "d", 30), ("d", "e", 40)])
    assert nb == {"a": 2, "b": 1, "c": 0, "d": 2, "e": 1}
    others = [{"index": 1, "num_registered": 2, "registered": ["d", "e"]}]
    r = unregistered_reasons(names, {"a", "b"}, {"a": 9, "b": 9, "c": 9, "d": 9, "e": 0}, nb, others)
    assert r == {
        "c": "no verified matches with any other photo",
        "d": "in separate model 1 (2 photos)",
        "e": "no SIFT features",
    }


def test_known_intrinsics_are_scaled_to_the_working_copies(tmp_path):
    k = tmp_path / "K.txt"
    k.write_text("2905.88 0 1416\n0 2905.88 1064\n0 0 1\n")
    cam = parse_intrinsics(k, OPENCV)
    assert cam.params(OPENCV) == (2905.88, 2905.88, 1416.0, 1064.0)
    (g,) = group_cameras([_info("a.jpg"), _info("b.jpg")], CameraInitConfig("PINHOLE", intrinsics=cam))
    assert g.prior_focal and g.params == (1452.94, 1452.94, 708.25, 532.25)  # scale 0.5, +0.5 px centre shift
    (tmp_path / "bad.txt").write_text("1 2 3")
    with pytest.raises(InputError, match="3x3 camera matrix"):
        parse_intrinsics(tmp_path / "bad.txt", OPENCV)


def test_images_numbered_by_name_keep_their_features(tmp_path):
    """Extraction order must not decide image ids (they steer the mapper): ids follow the names."""
    import sqlite3

    import numpy as np
    from PIL import Image

    from occlusar.sfm import colmap_adapter as colmap

    rng = np.random.default_rng(0)
    for n in "abc":
        Image.fromarray(rng.integers(0, 255, (120, 160), dtype=np.uint8).repeat(2, 0).repeat(2, 1)).save(
            tmp_path / f"{n}.png"
        )
    db = tmp_path / "database.db"
    for names in (["c.png"], ["a.png", "b.png"]):  # c first: ids c=1, a=2, b=3
        colmap.extract_sift(db, tmp_path, names, "SIMPLE_RADIAL", None, 500, num_threads=1)
    before = colmap.read_features(db)
    assert colmap.database_images(db)["c.png"]["image_id"] == 1
    colmap.number_images_by_name(db)
    ids = {n: d["image_id"] for n, d in colmap.database_images(db).items()}
    assert ids == {"a.png": 1, "b.png": 2, "c.png": 3}
    after = colmap.read_features(db)
    for n in before:
        assert all(np.array_equal(x, y) for x, y in zip(before[n], after[n]))
    con = sqlite3.connect(db)
    frames = dict(con.execute("SELECT data_id, frame_id FROM frame_data"))
    con.close()
    assert frames == {1: 1, 2: 2, 3: 3}
