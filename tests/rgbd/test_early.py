"""`rgbd.early.EarlyDecode`: the first frames decoded on a thread of their own give what `read` gives."""

import numpy as np
import pytest

from occlusar.rgbd.config import FuseConfig, open_sequence, selected_frames
from occlusar.rgbd.early import EarlyDecode
from occlusar.rgbd.io import FrameError

from .test_watchdog import small_sequence


@pytest.fixture
def sequence(scene, tmp_path):
    small_sequence(scene, tmp_path / "rgbd")
    return tmp_path / "rgbd"


def test_early_frames_are_those_read_would_give_and_the_count_is_bounded(sequence):
    cfg = FuseConfig(rgbd=sequence, stride=2)
    seq = open_sequence(cfg)
    frames = selected_frames(seq, cfg)
    assert [f.index for f in frames] == [0, 2, 4]
    pair = seq.width * seq.height * 5
    early = EarlyDecode(seq, frames, max_bytes=2 * pair)
    assert early.count == 2
    for k in range(early.count):
        rgb, depth = early.take(k)
        rgb0, depth0 = seq.read(frames[k])
        assert depth.dtype == np.float32 and np.array_equal(depth, depth0) and np.array_equal(rgb, rgb0)
    with pytest.raises(RuntimeError, match="taken twice"):
        early.take(0)
    early.stop()


def test_a_bad_early_frame_raises_its_frame_error_where_it_is_taken(sequence):
    (sequence / "depth" / "000001.png").write_bytes(b"not a png")
    seq = open_sequence(FuseConfig(rgbd=sequence))
    early = EarlyDecode(seq, seq.frames)
    assert early.count == len(seq.frames)
    early.take(0)
    with pytest.raises(FrameError, match="000001.png: unreadable depth"):
        early.take(1)
    assert early.take(2)[1].shape == (seq.height, seq.width)
    early.stop()
