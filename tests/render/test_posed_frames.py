"""The composite's reader thread: frames and poses in order, errors handed over, stops when left early."""

import threading

import numpy as np
import pytest

from occlusar.render.threads import TIMED, PosedFrames


class Frames:
    count = 50

    def frames(self):
        for i in range(self.count):
            yield i, i / 10.0, np.full((4, 4, 3), i, np.uint8)


class Poses:
    def __init__(self, fail_at=None):
        self.fail_at, self.calls = fail_at, []

    def cam_from_world(self, i, rgb):
        self.calls.append(threading.current_thread().name)
        if i == self.fail_at:
            raise RuntimeError(f"tracker failed on frame {i}")
        return None if i % 7 == 3 else np.eye(4) * (i + 1)


def test_frames_come_in_order_with_their_poses_from_another_thread():
    sec = dict.fromkeys(TIMED, 0.0)
    poses = Poses()
    with PosedFrames(Frames(), poses, sec) as posed:
        out = list(posed)
    assert [o[0] for o in out] == list(range(50))
    assert all(o[2][0, 0, 0] == o[0] for o in out)
    assert all((o[3] is None) == (o[0] % 7 == 3) for o in out)
    assert all(o[3] is None or o[3][0, 0] == o[0] + 1 for o in out)
    assert set(poses.calls) == {"composite-reader"}
    assert sec["decode"] > 0 and sec["tracking"] > 0


def test_an_error_in_the_thread_is_raised_by_the_iteration():
    with pytest.raises(RuntimeError, match="frame 5"):
        with PosedFrames(Frames(), Poses(fail_at=5), dict.fromkeys(TIMED, 0.0)) as posed:
            for _ in posed:
                pass


def test_leaving_early_stops_the_thread():
    poses = Poses()
    pf = PosedFrames(Frames(), poses, dict.fromkeys(TIMED, 0.0), depth=2)
    with pf as posed:
        for i, *_ in posed:
            if i == 3:
                break
    assert not pf.thread.is_alive()
    assert len(poses.calls) < 10  # it read at most a few frames ahead


class AheadPoses(Poses):
    """A pose source with `ahead`: records (frame, k, poses asked so far) of each early look."""

    def __init__(self):
        super().__init__()
        self.looks = []

    def ahead(self, rgb, k):
        self.looks.append((int(rgb[0, 0, 0]), k, len(self.calls)))


def test_a_source_with_ahead_sees_each_frame_k_poses_early():
    poses = AheadPoses()
    with PosedFrames(Frames(), poses, dict.fromkeys(TIMED, 0.0), lookahead=3) as posed:
        out = list(posed)
    assert [o[0] for o in out] == list(range(50))
    assert [j for j, _, _ in poses.looks] == list(range(2, 50))  # once each; the first two never held up
    assert all(1 <= k <= 3 and asked == j - k for j, k, asked in poses.looks)
    assert [k for j, k, _ in poses.looks if j >= 5] == [3] * 45
