"""The light stage's shadow visibility: hard for the searches' keys, a penumbra for a key with a size."""

import numpy as np
import trimesh

from occlusar.light.model import KeyLight
from occlusar.light.stage import shadow_visibility
from occlusar.light.visibility import ShadowRays


def _scene():
    """A 4 m floor at z = 0 under a 1 m box floating 1 m above it (z 1-2 m); floor points along x through its
    shadow, normals up."""
    floor_v = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], np.float64)
    floor_f = np.array([[0, 1, 2], [0, 2, 3]])
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    box.apply_translation((0, 0, 1.5))
    v = np.r_[floor_v, box.vertices]
    f = np.r_[floor_f, box.faces + 4]
    x = np.linspace(-1.0, 1.0, 81)
    pts = np.c_[x, np.zeros_like(x), np.zeros_like(x)]
    return ShadowRays(v, f), pts, np.tile([0.0, 0, 1], (len(x), 1)), x


def test_hard_for_size_zero_soft_for_a_sized_key():
    rays, pts, nrm, x = _scene()
    vis = shadow_visibility(rays, pts, nrm, 1e-3)
    up = (0.0, 0.0, 1.0)
    hard = vis([KeyLight("directional", up, size=0.0)])
    assert hard.shape == (1, len(x))
    assert np.array_equal(hard[0], rays.hard_visibility(pts, nrm, [KeyLight("directional", up, size=0.0)], 1e-3)[0])
    assert set(np.unique(hard)) == {0.0, 1.0}
    # a sun of 0.2 rad over the box (z 1-2 m, edges at |x| = 0.5): the shadow's edge on the floor is blurred
    # over about 1-2 m x tan(0.2) = 0.2-0.4 m either side
    both = vis([KeyLight("directional", up, size=0.0), KeyLight("directional", up, size=0.2)])
    assert np.array_equal(both[0], hard[0])
    soft = both[1]
    penumbra = np.abs(np.abs(x) - 0.5) < 0.1
    assert np.all((soft[penumbra] > 0) & (soft[penumbra] < 1))
    assert np.all(soft[np.abs(x) < 0.2] == 0) and np.all(soft[np.abs(x) > 0.85] == 1)
    # subsets by index give the same rows
    idx = np.array([3, 40, 60])
    assert np.array_equal(vis([KeyLight("directional", up, size=0.2)], idx)[0], soft[idx])
