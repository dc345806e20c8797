"""Pairing of two timestamp streams (occlusar.timestamps)."""

import numpy as np

from occlusar.timestamps import associate, nearest_in_time


def test_associate_pairs_one_to_one_and_nearest_in_time_may_repeat():
    a = np.array([0.00, 0.033, 0.066, 0.100, 0.500])
    b = np.array([0.005, 0.030, 0.040, 0.090, 0.300])
    assert associate(a, b, 0.02) == [(0, 0), (1, 1), (3, 3)]  # 0.066: 0.040 is 26 ms away
    assert associate(b, a, 0.02) == [(0, 0), (1, 1), (3, 3)]
    # 0.040 is nearest to 0.033 too, but 0.030 was taken by the closer pair; a lookup may reuse samples
    assert list(nearest_in_time([0.033, 0.036, 0.2, 0.5], b, 0.02)) == [1, 2, -1, -1]
    assert list(nearest_in_time([0.036, 0.0], [0.030], 0.01)) == [0, -1]
    assert len(nearest_in_time([], b)) == 0 and list(nearest_in_time([1.0], [])) == [-1]
