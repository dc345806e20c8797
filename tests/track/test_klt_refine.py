"""KLT on the half-size frame refined at full size: the poses of the full-size pyramid, the cost of half."""

import numpy as np
import pytest

from occlusar.camera import Camera
from occlusar.geometry import rotation_error_deg
from occlusar.track import Tracker, TrackerConfig


@pytest.fixture(scope="module")
def big(synth):
    """The synthetic video at twice its size (1280x960: KLT runs downscaled there), its camera scaled to it."""
    import cv2

    frames = [cv2.resize(f, (2 * synth.w, 2 * synth.h), interpolation=cv2.INTER_LINEAR) for f in synth.frames[:20]]
    K = np.diag([2.0, 2.0, 1.0]) @ synth.K  # COLMAP's pixel convention scales exactly
    return frames, Camera.from_K(K, 2 * synth.w, 2 * synth.h)


def _track(tmap, camera, frames, **cfg):
    import cv2

    cv2.setRNGSeed(0)
    tr = Tracker(tmap, camera, TrackerConfig(**cfg))
    return [tr.process(f) for f in frames], tr


def test_refined_half_size_klt_keeps_the_full_size_poses(synth, synth_map, big):
    frames, camera = big
    full, _ = _track(synth_map, camera, frames, klt_max_side=0)
    half, tr = _track(synth_map, camera, frames)  # the default: half size, refined at full size
    assert tr._klt_s == 0.5 and tr._klt_refine and tr._klt_win == 11
    assert all(p.cam_from_world is not None for p in full + half)
    assert sum(p.status == "tracked" for p in half) >= 18
    rot = [rotation_error_deg(a.cam_from_world[:3, :3], b.cam_from_world[:3, :3]) for a, b in zip(half, full)]
    truth = [rotation_error_deg(p.cam_from_world[:3, :3], T[:3, :3]) for p, T in zip(half, synth.video_cfw)]
    # the full-size poses within a small fraction of their error (without the refinement: 0.013 / 0.066 deg)
    assert np.median(rot) < 0.003 and max(rot) < 0.02
    assert np.median(truth) < 0.02
    assert np.median([p.n_inliers for p in half]) >= 0.9 * np.median([p.n_inliers for p in full])


def test_no_refinement_at_or_below_the_klt_side(synth, synth_map):
    tr = Tracker(synth_map, synth.camera, TrackerConfig(klt_max_side=640))
    assert tr._klt_s == 1.0 and not tr._klt_refine and tr._klt_win == TrackerConfig.klt_win


def test_the_backward_check_at_full_size_alone_keeps_the_poses(synth, synth_map, big):
    """The backward KLT starts at the known answer: without a pyramid level above the frame (the default)
    it keeps the poses of the two-level check."""
    assert TrackerConfig().klt_back_levels == 0
    frames, camera = big
    one, _ = _track(synth_map, camera, frames, klt_back_levels=1)
    none, _ = _track(synth_map, camera, frames)
    assert all(p.cam_from_world is not None for p in one + none)
    rot = [rotation_error_deg(a.cam_from_world[:3, :3], b.cam_from_world[:3, :3]) for a, b in zip(none, one)]
    assert np.median(rot) < 0.003 and max(rot) < 0.02
    assert np.median([p.n_inliers for p in none]) >= 0.95 * np.median([p.n_inliers for p in one])
