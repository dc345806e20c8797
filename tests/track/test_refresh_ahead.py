"""A refresh's SIFT detected ahead (`Tracker.ahead`) gives the same poses, and the refreshes take it."""

import threading

import numpy as np

import occlusar.track.tracker as tracker_mod
from occlusar.track import Tracker, TrackerConfig


def _track(synth, tmap, lookahead):
    """Track 30 frames, refreshing every 4, showing each frame `lookahead` frames early as the composite's
    reader does; returns the poses, the refreshes' own detections and the threads the early ones ran in."""
    import cv2

    cv2.setRNGSeed(0)  # PnP's RANSAC draws from OpenCV's generator of the calling thread
    tr = Tracker(tmap, synth.camera, TrackerConfig(refresh_every=4, refresh_every_healthy=4, lift=False))
    here, threads = [], set()
    real_detect, real_ahead = tracker_mod.detect_sift, tracker_mod.detect_sift_gray

    def detect_here(*a):
        here.append(1)
        return real_detect(*a)

    def detect_ahead(*a):
        threads.add(threading.current_thread().name)
        return real_ahead(*a)

    tracker_mod.detect_sift, tracker_mod.detect_sift_gray = detect_here, detect_ahead
    try:
        frames = synth.frames[:30]
        poses = []
        for i, f in enumerate(frames):
            if lookahead and i >= 1 and i + lookahead < len(frames):
                if i == 1:  # the reader's first fill after the first frame
                    for k in range(1, lookahead):
                        tr.ahead(frames[i + k], k)
                tr.ahead(frames[i + lookahead], lookahead)
            poses.append(tr.process(f))
    finally:
        tracker_mod.detect_sift, tracker_mod.detect_sift_gray = real_detect, real_ahead
    return poses, tr.counts["refresh"], len(here), threads


def test_refresh_sift_detected_ahead_gives_the_same_poses(synth, synth_map):
    base, n_refresh, here0, _ = _track(synth, synth_map, 0)
    poses, n_refresh2, here, threads = _track(synth, synth_map, 3)
    assert n_refresh >= 5 and n_refresh2 == n_refresh
    assert here0 == n_refresh  # without: every refresh detects in the tracker's thread
    assert here <= 1 and threads == {"sift-refresh_0"}  # with: the refreshes take what was detected ahead
    assert [p.status for p in poses] == [p.status for p in base]
    for p, q in zip(poses, base):
        assert (p.cam_from_world is None) == (q.cam_from_world is None)
        if p.cam_from_world is not None:
            assert np.array_equal(p.cam_from_world, q.cam_from_world)


def test_an_early_detection_of_other_pixels_is_not_used(synth, synth_map):
    import cv2

    cfg = TrackerConfig(refresh_every=4, refresh_every_healthy=4, lift=False)
    cv2.setRNGSeed(0)
    ref = Tracker(synth_map, synth.camera, cfg)
    want = [ref.process(f).cam_from_world for f in synth.frames[:5]]
    cv2.setRNGSeed(0)
    tr = Tracker(synth_map, synth.camera, cfg)
    got = [tr.process(synth.frames[0]).cam_from_world]
    tr.ahead(synth.frames[10], 3)  # shown as the frame 3 later (frame 4, which refreshes), but not its pixels
    assert len(tr._ahead) == 1
    got += [tr.process(f).cam_from_world for f in synth.frames[1:5]]
    assert tr.counts["refresh"] == 1 and not tr._ahead
    assert all(np.array_equal(a, b) for a, b in zip(got, want))


def test_guesses_for_frames_gone_by_are_dropped(synth, synth_map):
    cfg = TrackerConfig(refresh_every=4, refresh_every_healthy=4, lift=False)
    tr = Tracker(synth_map, synth.camera, cfg)
    tr.process(synth.frames[0])
    tr.ahead(synth.frames[4], 3)  # frame 4's refresh, by the count
    for f in synth.frames[1:4]:
        tr.process(f)
    tr.reset()  # frame 4 relocalises instead: no refresh takes the guess
    tr.process(synth.frames[4])
    tr.ahead(synth.frames[8], 3)  # the next guess drops the stale one
    assert [at for at, _ in tr._ahead] == [8]
