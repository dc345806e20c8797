"""occlusar.camera: conventions, scaling policy, every --intrinsics format, the 0.5 px shift."""

import json
import logging

import cv2
import numpy as np
import pytest

from occlusar.camera import COLMAP, OPENCV, Camera, parse_intrinsics
from occlusar.errors import InputError


def test_conversions_shift_the_principal_point_by_half_a_pixel():
    cam = Camera.from_params(500, 510, 320, 240, 640, 480, convention=OPENCV)
    assert cam.params(COLMAP) == (500, 510, 320.5, 240.5)
    assert cam.params(OPENCV) == (500, 510, 320, 240)
    np.testing.assert_allclose(cam.K_opencv, [[500, 0, 320], [0, 510, 240], [0, 0, 1]])
    np.testing.assert_allclose(cam.K_colmap - cam.K_opencv, [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])
    back = Camera.from_K(cam.K_colmap, 640, 480, convention=COLMAP)
    assert back == cam


def test_half_pixel_shift_against_cv2_projection():
    """cv2.projectPoints with K_opencv lands 0.5 px before Camera.project (COLMAP) on both axes,
    distortion included, and a point through the centre of pixel (col 7, row 3) is at (7.5, 3.5)."""
    cam = Camera.from_params(400, 420, 160.5, 120.5, 320, 240, dist=(-0.1, 0.02, 0.001, -0.002))
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.4, 0.4, (50, 2)), rng.uniform(1, 3, 50)])
    uv_cv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K_opencv, cam.dist_array)
    np.testing.assert_allclose(cam.project(pts), uv_cv.reshape(-1, 2) + 0.5, atol=1e-9)

    pinhole = Camera.from_params(400, 400, 160, 120, 320, 240)
    ray = np.array([(7.5 - 160) / 400, (3.5 - 120) / 400, 1.0])  # through the centre of pixel (row 3, col 7)
    np.testing.assert_allclose(pinhole.project(ray[None]), [[7.5, 3.5]])
    uv_cv, _ = cv2.projectPoints(ray[None], np.zeros(3), np.zeros(3), pinhole.K_opencv, None)
    np.testing.assert_allclose(uv_cv.reshape(2), [7.0, 3.0])  # OpenCV: pixel centres at integers


def test_scaling_is_exact_in_colmap_convention():
    cam = Camera.from_params(500, 500, 320, 240, 640, 480)
    half = cam.scaled_to(320, 240)
    assert half.size == (320, 240) and half.params() == (250, 250, 160, 120)
    pts = np.array([[0.1, -0.2, 2.0], [0.3, 0.25, 1.5]])
    np.testing.assert_allclose(half.project(pts), cam.project(pts) / 2)
    # in OpenCV's convention the same scaling reads (c + 0.5) * s - 0.5
    assert half.params(OPENCV)[2] == pytest.approx((cam.params(OPENCV)[2] + 0.5) / 2 - 0.5)
    assert cam.scaled_to(640, 480) is cam


def test_scaling_policy_warns_above_1_percent_and_raises_above_5(caplog):
    cam = Camera.from_params(500, 500, 320, 240, 640, 480)
    with caplog.at_level(logging.WARNING):
        cam.scaled_to(1280, 966)  # 0.6 %: silent
    assert not caplog.records
    with caplog.at_level(logging.WARNING):
        c = cam.scaled_to(1280, 980)  # 2.0 %: warned, each axis scaled on its own
    assert "aspect" in caplog.text
    assert c.fx == pytest.approx(1000) and c.fy == pytest.approx(500 * 980 / 480)
    with pytest.raises(InputError, match="aspect"):
        cam.scaled_to(1280, 720)  # 4:3 -> 16:9


def test_unknown_size_is_adopted_without_scaling():
    cam = parse_intrinsics("500,500,320,240", COLMAP)
    assert cam.size is None
    assert cam.scaled_to(1280, 720).params() == (500, 500, 320, 240)
    assert cam.scaled_to(1280, 720).size == (1280, 720)


def test_text_format():
    cam = parse_intrinsics("500, 510, 320.5, 240.5", COLMAP)
    assert cam.params() == (500, 510, 320.5, 240.5) and cam.dist == (0, 0, 0, 0)
    cam = parse_intrinsics("500,500,320,240,-0.1,0.01,0,0", OPENCV)
    assert cam.params() == (500, 500, 320.5, 240.5) and cam.dist == (-0.1, 0.01, 0, 0)
    assert parse_intrinsics("500,500,320,240,-0.1", COLMAP).dist == (-0.1, 0, 0, 0)


@pytest.mark.parametrize("bad", ["1,2,3", "a,b,c,d", "0,500,320,240", "500,500,320,240,1,2,3", "nan,1,1,1", "x.json"])
def test_text_format_rejects(bad):
    with pytest.raises(InputError, match="--intrinsics"):
        parse_intrinsics(bad, COLMAP)


def test_json_formats(tmp_path):
    K = [[500, 0, 320], [0, 500, 240], [0, 0, 1]]
    p = tmp_path / "cam.json"
    p.write_text(json.dumps({"K": K, "width": 640, "height": 480, "dist": [-0.1, 0.01]}))
    cam = parse_intrinsics(p, COLMAP)
    assert cam.size == (640, 480) and cam.params() == (500, 500, 320, 240) and cam.dist == (-0.1, 0.01, 0, 0)
    assert parse_intrinsics(p, OPENCV).params() == (500, 500, 320.5, 240.5)
    # synth truth: under "video", with a convention key that wins over the command's
    p.write_text(
        json.dumps(
            {
                "photos": {"K": K, "width": 1, "height": 1},
                "video": {"K": K, "width": 320, "height": 240},
                "convention": "COLMAP/pyrender",
            }
        )
    )
    cam = parse_intrinsics(p, OPENCV)
    assert cam.size == (320, 240) and cam.params() == (500, 500, 320, 240)
    # RGB-D folder intrinsics.json: OpenCV values, said so
    p.write_text(json.dumps({"K": K, "width": 640, "height": 480, "convention": "OpenCV (pixel centres at integers)"}))
    assert parse_intrinsics(p, COLMAP).params() == (500, 500, 320.5, 240.5)
    # Open3D's PinholeCameraIntrinsic: column-major, no size
    p.write_text(json.dumps({"intrinsic_matrix": [525, 0, 0, 0, 526, 0, 319.5, 239.5, 1]}))
    cam = parse_intrinsics(p, OPENCV)
    assert cam.size is None and cam.params(OPENCV) == (525, 526, 319.5, 239.5)
    p.write_text("{not json")
    with pytest.raises(InputError, match="JSON"):
        parse_intrinsics(p, COLMAP)
    p.write_text(json.dumps({"width": 3}))
    with pytest.raises(InputError, match="K"):
        parse_intrinsics(p, COLMAP)


def test_k_txt_format(tmp_path):
    p = tmp_path / "K.txt"
    p.write_text("700 0 400\n0 710 300\n0 0 1\n")
    assert parse_intrinsics(p, OPENCV).params(OPENCV) == (700, 710, 400, 300)
    assert parse_intrinsics(str(p), COLMAP).params(COLMAP) == (700, 710, 400, 300)
    p.write_text("1 2 3\n")
    with pytest.raises(InputError, match="3x3"):
        parse_intrinsics(p, OPENCV)
    p.write_text("700 0 400\n0 710 300\n1 0 1\n")
    with pytest.raises(InputError, match="camera matrix"):
        parse_intrinsics(p, OPENCV)


def test_roundtrip_json(tmp_path):
    cam = Camera.from_params(500, 505, 320.5, 240.5, 640, 480, dist=(0.1, 0, 0, 0))
    p = tmp_path / "c.json"
    p.write_text(json.dumps(cam.to_json()))
    assert parse_intrinsics(p, OPENCV) == cam
