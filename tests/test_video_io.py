import numpy as np
import pytest

from occlusar.errors import InputError
from occlusar.video_io import VideoWriter, open_frames


def test_video_roundtrip(tmp_path):
    path = tmp_path / "v.mp4"
    with VideoWriter(path, 30, 64, 48) as w:
        for i in range(10):
            w.write(np.full((48, 64, 3), i * 20, np.uint8))
    src = open_frames(path)
    assert (src.width, src.height, src.count) == (64, 48, 10) and abs(src.fps - 30) < 1e-6
    frames = list(src.frames())
    assert len(frames) == 10 and abs(frames[1][1] - 1 / 30) < 1e-3
    assert abs(int(frames[5][2].mean()) - 100) <= 3


def test_failed_write_leaves_nothing(tmp_path):
    path = tmp_path / "v.mp4"
    with pytest.raises(RuntimeError):
        with VideoWriter(path, 30, 64, 48) as w:
            w.write(np.zeros((48, 64, 3), np.uint8))
            raise RuntimeError
    assert list(tmp_path.iterdir()) == []


def test_bad_inputs(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        open_frames(tmp_path / "nope.mp4")
    (tmp_path / "junk.mp4").write_bytes(b"not a video at all")
    with pytest.raises(InputError, match="cannot read video"):
        open_frames(tmp_path / "junk.mp4")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no frames"):
        open_frames(tmp_path / "empty")
