"""The light stage's shadow visibility: hard for the searches' keys, a penumbra for a key with a size."""

import numpy as np
import trimesh

from occlusar.light.model import KeyLight
from occlusar.light.stage import shadow_visibility
from occlusar.light.visibility import ShadowRays, _disc_offsets, _in_plane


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


def _closest_hit_reference(rays: ShadowRays, pts, nrm, key, offset, off=(0.0, 0.0)):
    """One sample's visibility by closest-hit casting (the caster's `cast_rays`): what the any-hit query must give."""
    p = pts + offset * nrm
    r = np.empty((len(p), 6), np.float32)
    r[:, :3] = p
    if key.kind == "point":
        r[:, 3:] = np.asarray(key.position) - p
        return ~(rays.caster.cast_rays(r)["t_hit"] < 0.999)
    r[:, 3:] = key.direction
    return ~np.isfinite(rays.caster.cast_rays(r)["t_hit"])


def test_any_hit_queries_in_spatial_order_answer_as_closest_hit_casts():
    rays, _, _, _ = _scene()
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(-2, 2, (3000, 2)), np.zeros(3000)]  # the floor, in no order
    nrm = np.tile([0.0, 0, 1], (len(pts), 1))
    keys = [
        KeyLight("point", (0.0, 0, 1), position=(0.3, -0.2, 2.0005), size=0.0),  # just above the box's top
        KeyLight("directional", (0.0, 0.6, 0.8), size=0.0),
        KeyLight("point", (0.0, 0, 1), position=(1.5, 1.0, 1.2), size=0.0),
        KeyLight("directional", (0.6, 0.0, 0.8), size=0.0),
    ]
    got = rays.hard_visibility(pts, nrm, keys, 1e-3)
    want = np.stack([_closest_hit_reference(rays, pts, nrm, k, 1e-3) for k in keys])
    assert 0.05 < want.mean() < 0.95 and np.array_equal(got, want)
    # a sized key's samples: each sample as one closest-hit cast, summed in sample order
    sized = (
        KeyLight("point", (0.0, 0, 1), position=(0.3, -0.2, 2.5), size=0.3),
        KeyLight("directional", (0.0, 0.6, 0.8), size=0.2),
    )
    for key in sized:
        seen = np.zeros(len(pts), np.float32)
        for off in _disc_offsets(8, 0):
            if key.kind == "point":
                axis = np.asarray(key.position) - (pts + 1e-3 * nrm).mean(0)
                k = KeyLight("point", key.direction, position=tuple(key.position + key.size * _in_plane(axis, off)))
            else:
                d = np.asarray(key.direction) + np.tan(key.size) * _in_plane(np.asarray(key.direction), off)
                k = KeyLight("directional", tuple(d / np.linalg.norm(d)))
            seen += _closest_hit_reference(rays, pts, nrm, k, 1e-3)
        soft = rays.visibility(pts, nrm, key, 8, 0, 1e-3)
        assert soft.dtype == np.float32 and 0 < soft.mean() < 1 and np.array_equal(soft, seen / 8)
    assert rays.hard_visibility(pts[:0], nrm[:0], keys, 1e-3).shape == (4, 0)
