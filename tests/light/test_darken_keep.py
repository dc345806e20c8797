"""The pixels the shadows' darkening keeps: the objects' covered pixels, found in the darkened rectangle alone."""

from types import SimpleNamespace

import numpy as np

from occlusar.composite.light_pass import _covered, _covered_in


def test_the_rectangles_covered_pixels_are_those_of_the_whole_frames_cover():
    rng = np.random.default_rng(4)
    mask = np.where(rng.random((48, 64)) < 0.3, 255, 0).astype(np.uint8)
    ys, xs = np.nonzero(mask == 0)
    pick = rng.choice(len(ys), 40, replace=False)
    for lost in (None, (ys[pick], xs[pick])):  # with and without the half-covered pixels the matte left out
        frame = SimpleNamespace(mask=mask, rendered=SimpleNamespace(half_lost=lost))
        whole = _covered(frame)
        for rect in ((0, 0, 64, 48), (5, 7, 30, 40), (60, 0, 64, 3), (10, 10, 11, 11)):
            x0, y0, x1, y1 = rect
            assert np.array_equal(_covered_in(frame, rect), whole[y0:y1, x0:x1] > 0)
    assert _covered_in(SimpleNamespace(mask=None, rendered=None), (0, 0, 4, 4)) is None
