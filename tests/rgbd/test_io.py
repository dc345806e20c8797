"""RGB-D readers: TUM association by timestamp, Redwood pairing, intrinsics defaults, bad-input errors."""

import json
import logging

import cv2
import numpy as np
import pytest

from occlusar.camera import OPENCV, Camera, parse_intrinsics
from occlusar.errors import InputError
from occlusar.rgbd.io import FrameError, open_rgbd
from occlusar.timestamps import associate


def _write_tum(root, rgb_times, depth_times, size=(64, 48), depth_value=10000):
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    w, h = size
    for t in rgb_times:
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), np.full((h, w, 3), 128, np.uint8))
    for t in depth_times:
        cv2.imwrite(str(root / "depth" / f"{t:.6f}.png"), np.full((h, w), depth_value, np.uint16))
    (root / "rgb.txt").write_text("# colour\n" + "".join(f"{t:.6f} rgb/{t:.6f}.png\n" for t in rgb_times))
    (root / "depth.txt").write_text("# depth\n" + "".join(f"{t:.6f} depth/{t:.6f}.png\n" for t in depth_times))


def test_associate_pairs_nearest_within_max_dt_each_once():
    rgb = np.array([0.00, 0.033, 0.066, 0.100, 0.500])
    depth = np.array([0.005, 0.030, 0.040, 0.090, 0.300])
    pairs = associate(rgb, depth, 0.02)
    # 0.033 prefers 0.030 (3 ms) over 0.040; 0.066 has nothing within 20 ms once 0.040 is not closer than... 26 ms
    assert pairs == [(0, 0), (1, 1), (3, 3)]


def test_tum_reader_associates_by_timestamp_and_warns_about_the_rest(tmp_path, caplog):
    rgb_t = [1.000, 1.033, 1.066, 1.100]
    depth_t = [1.004, 1.037, 1.101, 2.000]  # 1.066 has no depth; 2.000 has no colour
    _write_tum(tmp_path, rgb_t, depth_t)
    with caplog.at_level(logging.WARNING):
        seq = open_rgbd(tmp_path)
    assert seq.layout == "tum" and len(seq) == 3
    assert [round(f.timestamp, 3) for f in seq.frames] == [1.004, 1.037, 1.101]
    assert seq.frames[2].rgb_path.name == "1.100000.png"
    assert "2 colour/depth images have no partner" in caplog.text and "1.066000" in caplog.text
    rgb, depth = seq.read(seq.frames[0])
    assert rgb.shape == (48, 64, 3) and rgb.dtype == np.uint8
    assert depth.dtype == np.float32 and np.allclose(depth, 2.0)  # 10000 / 5000
    # TUM fr1 defaults, scaled from 640x480 to 64x48
    assert np.allclose(seq.K_opencv[0, 0], 51.73) and np.allclose(seq.K_opencv[1, 1], 51.65)
    assert np.allclose(seq.K_opencv[:2, 2], [(318.6 + 0.5) / 10 - 0.5, (255.3 + 0.5) / 10 - 0.5])


def test_tum_options_override_defaults(tmp_path):
    _write_tum(tmp_path, [0.0, 0.1], [0.0, 0.1], depth_value=2000)
    cv2.imwrite(str(tmp_path / "depth" / "0.100000.png"), np.full((48, 64), 3000, np.uint16))
    cam = parse_intrinsics("100,101,31.5,23.5", OPENCV)
    seq = open_rgbd(tmp_path, intrinsics=cam, depth_scale=1000, max_depth=2.5)
    assert np.allclose(seq.K_opencv, [[100, 0, 31.5], [0, 101, 23.5], [0, 0, 1]])
    assert np.allclose(seq.K_colmap[:2, 2], [32.0, 24.0])
    # the camera as fuse's manifest records it (asdict), and as older versions recorded it
    from dataclasses import asdict

    assert open_rgbd(tmp_path, intrinsics=asdict(seq.camera)).camera == seq.camera
    assert np.allclose(open_rgbd(tmp_path, intrinsics=[100, 101, 31.5, 23.5]).K_opencv, seq.K_opencv)
    # a camera of another size is scaled to the images
    big = Camera.from_params(200, 202, 63.5, 47.5, 128, 96, convention=OPENCV)
    assert np.allclose(open_rgbd(tmp_path, intrinsics=big).K_opencv, seq.K_opencv)
    _, depth = seq.read(seq.frames[0])
    assert np.allclose(depth, 2.0)  # 2000 / 1000
    with pytest.raises(FrameError, match="empty depth frame"):  # 3.0 m > --max-depth 2.5: nothing left
        seq.read(seq.frames[1])


def test_intrinsics_json_in_the_folder_is_used(tmp_path):
    _write_tum(tmp_path, [0.0], [0.0])
    K = [[60.0, 0, 32.0], [0, 60.0, 24.0], [0, 0, 1]]
    (tmp_path / "intrinsics.json").write_text(json.dumps({"K": K}))
    assert np.allclose(open_rgbd(tmp_path).K_opencv, K)  # OpenCV convention, as TUM's own


@pytest.mark.parametrize("missing", ["rgb.txt", "depth.txt"])
def test_missing_list_file_is_a_one_line_error(tmp_path, missing):
    _write_tum(tmp_path, [0.0], [0.0])
    (tmp_path / missing).unlink()
    with pytest.raises(InputError, match=f"{missing} is missing"):
        open_rgbd(tmp_path, layout="tum")


def test_unassociated_timestamps_are_an_error(tmp_path):
    _write_tum(tmp_path, [0.0, 0.1], [5.0, 5.1])
    with pytest.raises(InputError, match="no colour timestamp lies within"):
        open_rgbd(tmp_path)


def test_wrong_depth_dtype_and_size(tmp_path):
    _write_tum(tmp_path, [0.0, 0.1, 0.2], [0.0, 0.1, 0.2])
    cv2.imwrite(str(tmp_path / "depth" / "0.100000.png"), np.full((48, 64), 7, np.uint8))  # 8-bit
    cv2.imwrite(str(tmp_path / "depth" / "0.200000.png"), np.full((40, 60), 7, np.uint16))  # other size
    seq = open_rgbd(tmp_path)
    with pytest.raises(FrameError, match="16-bit"):
        seq.read(seq.frames[1])
    with pytest.raises(FrameError, match="differs from the sequence"):
        seq.read(seq.frames[2])
    cv2.imwrite(str(tmp_path / "depth" / "0.000000.png"), np.full((48, 64), 7, np.uint8))
    with pytest.raises(InputError, match="16-bit"):  # the first frame decides the sequence: error at open
        open_rgbd(tmp_path)


def test_bad_folder_and_options(tmp_path):
    with pytest.raises(InputError, match="not a folder"):
        open_rgbd(tmp_path / "nope")
    with pytest.raises(InputError, match="not an RGB-D folder"):
        open_rgbd(tmp_path)
    with pytest.raises(InputError, match="fx,fy,cx,cy"):
        parse_intrinsics("1,2,3", OPENCV)
    assert parse_intrinsics("517.3,516.5,318.6,255.3", OPENCV).params(OPENCV) == (517.3, 516.5, 318.6, 255.3)


def test_redwood_layout_pairs_by_stem_and_uses_scale_1000(tmp_path):
    (tmp_path / "color").mkdir()
    (tmp_path / "depth").mkdir()
    for i in range(3):
        cv2.imwrite(str(tmp_path / "color" / f"{i:06d}.jpg"), np.full((48, 64, 3), 90, np.uint8))
        cv2.imwrite(str(tmp_path / "depth" / f"{i:06d}.png"), np.full((48, 64), 1500, np.uint16))
    seq = open_rgbd(tmp_path)
    assert seq.layout == "redwood" and len(seq) == 3
    assert np.isclose(seq.frames[2].timestamp, 2 / 30)
    _, depth = seq.read(seq.frames[1])
    assert np.allclose(depth, 1.5)
    assert np.isclose(seq.K_opencv[0, 0], 52.5)  # PrimeSense 525 scaled to 64 px wide
