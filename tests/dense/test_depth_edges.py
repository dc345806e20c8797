"""Depth edges: the near side of a depth jump is found, a smoothly receding surface is not."""

import numpy as np

from occlusar.dense.depth import near_side_of_jumps


def test_near_side_of_a_jump_only():
    d = np.full((6, 10), 3.0, np.float32)
    d[:, :5] = 2.0  # a front surface (2 m) against a back one (3 m)
    d[0, 0] = np.nan
    m = near_side_of_jumps(d, 2, 0.1)
    assert m[:, 3:5].all() and not m[:, :3].any()  # the 2 px next to the edge, on the front side only
    assert not m[:, 5:].any()
    # a floor receding 1 % per pixel (grazing view) has no jump of 10 % within 2 px
    floor = (2.0 * 1.01 ** np.arange(40, dtype=np.float32))[:, None].repeat(8, 1)
    assert not near_side_of_jumps(floor, 2, 0.1).any()
