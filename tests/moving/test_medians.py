"""median_last gives np.median's values along the last axis (1-D and per row), odd and even lengths."""

import numpy as np

from occlusar.moving.medians import median_last


def test_median_last_equals_numpys_median():
    rng = np.random.default_rng(0)
    for n in (1, 2, 5, 8, 101):
        a = rng.normal(0, 3, n)
        assert median_last(a) == np.median(a)
        x = rng.normal(0, 3, (3, n)).astype(np.float32)
        assert np.array_equal(median_last(x), np.median(x, axis=1))
    ints = np.array([7, 1, 4, 10])  # integer pixel coordinates: the mean of the middle two as a float
    assert median_last(ints) == np.median(ints) == 5.5
