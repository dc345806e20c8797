"""The handheld video path and its motion-blurred frames."""

import numpy as np

from occlusar.geometry import rotation_error_deg
from occlusar.sfm.keyframes import laplacian_sharpness
from occlusar.synth.handheld import SHAKE_DEG, blur_plan, handheld_path, motion_blur
from occlusar.synth.scene import video_path


def test_handheld_shakes_the_sweep_a_little():
    n = 60
    hand, sweep = handheld_path(n, seed=3), video_path(n)
    rot = [rotation_error_deg(a[:3, :3], b[:3, :3]) for a, b in zip(hand, sweep)]
    move = [np.linalg.norm(a[:3, 3] - b[:3, 3]) for a, b in zip(hand, sweep)]
    assert 0.05 < max(rot) <= SHAKE_DEG * np.sqrt(3) + 1e-6 and 0.002 < max(move) < 0.03
    assert np.allclose(handheld_path(n, seed=3)[10], hand[10])  # seeded


def test_blur_plan_spares_ends_and_neighbours():
    plan = blur_plan(100, 0.1, seed=0)
    frames = sorted(plan)
    assert len(frames) == 10 and frames[0] >= 3 and frames[-1] <= 96
    assert all(b - a > 1 for a, b in zip(frames, frames[1:]))
    assert blur_plan(100, 0.0) == {}


def test_motion_blur_lowers_sharpness():
    rng = np.random.default_rng(0)
    img = np.repeat(rng.integers(0, 255, (120, 160, 1), dtype=np.uint8), 3, axis=2)
    import cv2

    sharp = laplacian_sharpness(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY))
    blurred = laplacian_sharpness(cv2.cvtColor(motion_blur(img, 12.0, 30.0), cv2.COLOR_RGB2GRAY))
    assert blurred < 0.3 * sharp
