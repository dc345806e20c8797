"""occlusar's own TSDF raycast: depth of fused analytic surfaces (plane, sphere) against the exact depth."""

import numpy as np

from occlusar.geometry import invert, world_from_cam_looking_at
from occlusar.rgbd.raycast import _find, block_table
from occlusar.rgbd.tsdf import TSDFVolume

VOXEL = 0.01


def _sphere_depth(K, cam_from_world, width, height, centre, radius):
    """Z-depth (H, W) of a sphere (world frame) seen through pixel centres at integers; 0 where missed."""
    world_from_cam = invert(cam_from_world)
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) @ world_from_cam[:3, :3].T
    oc = world_from_cam[:3, 3] - np.asarray(centre)
    a, b, c = (d * d).sum(-1), 2 * d @ oc, oc @ oc - radius**2
    disc = b * b - 4 * a * c
    z = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)  # t along d = camera depth
    return np.where(z > 0, z, 0).astype(np.float32)


def _fused(depth_fn, K, world_from_cams, size=(320, 240)):
    vol = TSDFVolume(voxel_size=VOXEL, trunc_voxels=4.0, max_depth=4.0, block_count=8000)
    for w in world_from_cams:
        d = depth_fn(K, invert(w), *size)
        vol.integrate(d, np.full(d.shape + (3,), 128, np.uint8), K, invert(w))
    return vol


def _compare(model, truth):
    both = (model > 0) & (truth > 0)
    return both, np.abs(model[both] - truth[both])


def test_raycast_of_a_fused_plane_is_the_analytic_depth_within_a_voxel(scene):
    K, planes_depth, look_at = scene
    wall = ((0.2, -1.0, 0.1, 2.0),)  # one tilted plane about 2 m ahead
    views = [look_at((x, -0.5, 1.0), (0.3, 2.0, 0.8)) for x in (-0.15, 0.0, 0.15)]
    vol = _fused(lambda K_, cw, w, h: planes_depth(K_, cw, w, h, planes=wall), K, views)
    query = look_at((0.07, -0.45, 1.05), (0.35, 2.0, 0.75))  # a pose between the fused ones
    truth = planes_depth(K, invert(query), 320, 240, planes=wall)
    model = vol.raycast_depth(K, invert(query), 320, 240)
    both, err = _compare(model, truth)
    assert both.mean() > 0.9
    assert np.percentile(err, 99) < VOXEL and np.median(err) < 0.2 * VOXEL
    assert abs(np.median(model[both] - truth[both])) < 0.1 * VOXEL  # no half-voxel bias
    assert not (model[truth == 0] > 0).any()  # nothing where there is no surface


def test_raycast_of_a_fused_sphere_is_the_analytic_depth_within_a_voxel():
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    centre, radius = np.array([0.4, 1.6, 0.9]), 0.35
    views = [world_from_cam_looking_at(np.array([x, -0.4, z]), centre) for x, z in ((0.1, 0.9), (0.6, 1.1), (0.3, 0.6))]
    vol = _fused(lambda K_, cw, w, h: _sphere_depth(K_, cw, w, h, centre, radius), K, views)
    query = world_from_cam_looking_at(np.array([0.35, -0.35, 0.85]), centre + [0.05, 0, 0])
    truth = _sphere_depth(K, invert(query), 320, 240, centre, radius)
    model = vol.raycast_depth(K, invert(query), 320, 240)
    both, err = _compare(model, truth)
    assert both.sum() > 0.9 * (truth > 0).sum() and (truth > 0).sum() > 5000
    # the limb is seen at grazing angles (depth changes fast across a pixel) and a projective TSDF of a curved
    # surface is not its exact distance: the bound is on the bulk
    assert np.percentile(err, 90) < VOXEL and np.median(err) < 0.25 * VOXEL
    assert abs(np.median(model[both] - truth[both])) < 0.1 * VOXEL


def test_raycast_from_behind_a_surface_and_of_an_empty_volume_sees_nothing(scene):
    K, planes_depth, look_at = scene
    wall = ((0.0, -1.0, 0.0, 2.0),)  # the plane y = 2, seen from y < 2
    front = look_at((0.0, 0.0, 1.0), (0.0, 2.0, 1.0))
    vol = _fused(lambda K_, cw, w, h: planes_depth(K_, cw, w, h, planes=wall), K, [front])
    assert (vol.raycast_depth(K, invert(front), 320, 240) > 0).mean() > 0.95
    behind = look_at((0.0, 2.5, 1.0), (0.0, 4.0, 1.0))  # beyond the plane, looking away from the cameras
    assert not (vol.raycast_depth(K, invert(behind), 320, 240) > 0).any()
    back = look_at((0.0, 3.0, 1.0), (0.0, 0.0, 1.0))  # beyond it, looking at its back
    assert (vol.raycast_depth(K, invert(back), 320, 240) > 0).mean() < 0.01
    empty = TSDFVolume(voxel_size=VOXEL, block_count=100)
    assert not empty.raycast_depth(K, invert(front), 64, 48).any()


def test_block_table_finds_every_key_and_only_those():
    rng = np.random.default_rng(0)
    keys = np.unique(rng.integers(-50, 50, (3000, 3)), axis=0).astype(np.int32)
    buf = rng.permutation(len(keys)).astype(np.int32)
    tk, tb = block_table(keys, buf)
    assert all(_find(tk, tb, *k) == b for k, b in zip(keys[::7], buf[::7]))
    present = {tuple(k) for k in keys}
    misses = [k for k in rng.integers(-60, 60, (500, 3)) if tuple(k) not in present]
    assert misses and all(_find(tk, tb, *k) == -1 for k in misses)
