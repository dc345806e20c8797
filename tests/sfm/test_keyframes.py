"""Keyframe choice on arrays: projected points of a synthetic camera path, sharpness with blurred dips."""

import numpy as np
import pytest

from occlusar.errors import InputError
from occlusar.sfm.keyframes import (
    FrameTracks,
    KeyframeConfig,
    blurred_frames,
    default_max_frames,
    every_keyframes,
    motion,
    select_keyframes,
)

W, H, F = 640, 480, 500.0
DIAG = float(np.hypot(W, H))


def _points(rng, n=600):
    """Points in front of the cameras at 2-6 m (depth variety: parallax when the camera moves)."""
    return np.c_[rng.uniform(-4, 4, n), rng.uniform(-3, 3, n), rng.uniform(2, 6, n)]


def _rot_y(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _tracks(points, centres, yaws_deg):
    """FrameTracks of every frame: points visible in the image, ids = point rows."""
    out = []
    for c, yaw in zip(centres, yaws_deg):
        R = _rot_y(yaw)  # cam_from_world rotation
        Xc = (points - c) @ R.T
        z = Xc[:, 2]
        uv = F * Xc[:, :2] / np.maximum(z[:, None], 1e-9) + [W / 2, H / 2]
        ok = (z > 0.5) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        out.append(FrameTracks(np.flatnonzero(ok).astype(np.int64), uv[ok].astype(np.float32)))
    return out


def _sideways(n=60, step=0.03):
    return np.c_[np.arange(n) * step, np.zeros(n), np.zeros(n)], np.zeros(n)


def test_blurred_frames_are_dips_below_their_neighbours():
    s = np.full(40, 1000.0) + np.random.default_rng(0).normal(0, 30, 40)
    s[[7, 20, 21]] = 300.0
    b = blurred_frames(s, ratio=0.6, window=7)
    assert set(np.flatnonzero(b)) == {7, 20, 21}
    assert not blurred_frames(np.full(40, 50.0)).any()  # a dull video is not blurred


def test_motion_rotation_has_no_parallax_translation_has():
    rng = np.random.default_rng(1)
    pts = _points(rng)
    rot = _tracks(pts, [np.zeros(3)] * 2, [0.0, 6.0])
    m = motion(rot[0], rot[1], DIAG)
    assert m.overlap > 0.7 and m.parallax < 1e-3
    tr = _tracks(pts, [np.zeros(3), np.array([0.4, 0, 0])], [0.0, 0.0])
    assert motion(tr[0], tr[1], DIAG).parallax > 0.01


def test_keyframes_chain_with_parallax_and_skip_blurred_frames():
    rng = np.random.default_rng(2)
    centres, yaws = _sideways()
    tracks = _tracks(_points(rng), centres, yaws)
    sharp = np.full(len(tracks), 1000.0)
    blurred = [5, 13, 14, 30, 41]
    sharp[blurred] = 200.0
    cfg = KeyframeConfig(min_parallax=0.01, min_overlap=0.5)
    sel = select_keyframes(sharp, tracks, DIAG, cfg, max_frames=100)
    keys = sel.keyframes
    assert len(keys) >= 5 and keys == sorted(keys)
    assert not set(keys) & set(blurred)
    assert set(np.flatnonzero(sel.blurred)) == set(blurred)
    for a, b in zip(keys, keys[1:]):
        m = motion(tracks[a], tracks[b], DIAG)
        assert m.overlap >= cfg.min_overlap
    # every neighbour pair but the last (the video's end) has at least the parallax step
    assert all(motion(tracks[a], tracks[b], DIAG).parallax >= 0.01 for a, b in zip(keys[:-2], keys[1:-1]))


def test_max_frames_raises_the_parallax_step():
    rng = np.random.default_rng(3)
    centres, yaws = _sideways(80)
    tracks = _tracks(_points(rng), centres, yaws)
    sharp = np.full(len(tracks), 1000.0)
    free = select_keyframes(sharp, tracks, DIAG, KeyframeConfig(min_parallax=0.005), max_frames=1000)
    capped = select_keyframes(sharp, tracks, DIAG, KeyframeConfig(min_parallax=0.005), max_frames=8)
    assert len(free.keyframes) > 8 >= len(capped.keyframes) >= 3
    assert capped.min_parallax > free.min_parallax
    assert capped.keyframes[-1] >= 60  # still spread along the whole video, not its first 8 steps


def test_camera_turning_on_the_spot_is_no_parallax():
    rng = np.random.default_rng(4)
    n = 40
    tracks = _tracks(_points(rng), [np.zeros(3)] * n, np.linspace(0, 8, n))
    with pytest.raises(InputError, match="no parallax"):
        select_keyframes(np.full(n, 1000.0), tracks, DIAG, KeyframeConfig(), max_frames=30)


def test_too_short_video():
    rng = np.random.default_rng(5)
    centres, yaws = _sideways(3, 0.3)
    tracks = _tracks(_points(rng), centres, yaws)
    with pytest.raises(InputError, match="too short"):
        select_keyframes(np.full(3, 1000.0), tracks, DIAG, KeyframeConfig(), max_frames=30)


def test_every_takes_the_sharpest_of_each_block():
    s = np.array([5, 9, 7, 1, 2, 8, 3, 3, 3, 3], float)
    b = np.zeros(10, bool)
    b[1] = True
    assert every_keyframes(s, b, 3) == [2, 5, 6, 9]


def test_default_max_frames_follows_the_length():
    assert default_max_frames(2.0, 60) == 30
    assert default_max_frames(2.0, 20) == 20
    assert default_max_frames(20.0, 600) == 100
    assert default_max_frames(600.0, 18000) == 300
