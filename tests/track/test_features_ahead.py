"""The guided matching's radius search and the first frame's SIFT detected ahead: same answers as without."""

import numpy as np
import pytest

from occlusar.track import features
from occlusar.track.features import detect_sift, detect_sift_ahead, pairs_within


def _brute_pairs(q, p, r):
    d2 = ((q[:, None, :] - p[None, :, :]) ** 2).sum(-1)
    return np.nonzero(d2 <= r * r)  # by query, then point


@pytest.mark.parametrize("lattice", [False, True])
def test_pairs_within_are_every_pair_in_the_radius_in_order(lattice):
    rng = np.random.default_rng(3)
    for r in (6.0, 2.0, 0.7):
        p = rng.uniform(-10, 110, (700, 2))
        q = rng.uniform(0, 100, (200, 2))
        if lattice:  # many pairs exactly `r` apart
            p, q = np.round(p / r) * r, np.round(q / r) * r
        qi, pj = pairs_within(q, p, r)
        bq, bp = _brute_pairs(q, p, r)
        assert len(qi) > 5
        assert np.array_equal(qi, bq) and np.array_equal(pj, bp)
    assert all(len(a) == 0 for a in pairs_within(np.zeros((0, 2)), p, 6.0))
    assert all(len(a) == 0 for a in pairs_within(q, np.zeros((0, 2)), 6.0))


def _frames(images):
    closed = []

    def gen():
        try:
            for i, im in enumerate(images):
                yield i, i / 30.0, im
        finally:
            closed.append(True)

    return gen(), closed


def test_first_frame_sift_detected_ahead_is_taken_once_for_that_frame():
    rng = np.random.default_rng(0)
    import cv2

    a = cv2.GaussianBlur((rng.random((360, 480, 3)) * 255).astype(np.uint8), (5, 5), 1.5)
    b = np.ascontiguousarray(a[:, ::-1])
    want_xy, want_desc = detect_sift(a, 300, 320)
    frames, closed = _frames([a, b])
    detect_sift_ahead(frames, 300, 320)
    fut = features._AHEAD[(300, 320)]
    fut.result(timeout=30)
    assert closed  # the one-frame decoder was closed
    calls = []
    real = features.detect_sift_gray
    features.detect_sift_gray = lambda *args: calls.append(1) or real(*args)
    try:
        xy, desc = detect_sift(b, 300, 320)  # another frame: detected here
        assert len(calls) == 1
        detect_sift_ahead(_frames([a])[0], 300, 320)
        features._AHEAD[(300, 320)].result(timeout=30)  # (its own detection not counted)
        calls.clear()
        xy, desc = detect_sift(a, 300, 320)  # that frame: the result from ahead
        assert len(calls) == 0 and (300, 320) not in features._AHEAD
        assert np.array_equal(xy, want_xy) and np.array_equal(desc, want_desc)
        detect_sift(a, 300, 320)  # taken once: the next call detects
        assert len(calls) == 1
    finally:
        features.detect_sift_gray = real
