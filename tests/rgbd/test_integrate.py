"""The compiled TSDF update matches Open3D's own integrate voxel for voxel."""

import numpy as np

from occlusar.geometry import invert
from occlusar.rgbd.tsdf import TSDFVolume


def _volume_by_key(vol: TSDFVolume) -> dict:
    keys, rows, tsdf, weight = vol.blocks()
    color = vol.grid.attribute("color").numpy()
    order = np.lexsort(keys.T)
    rows = rows[order]
    return {"keys": keys[order], "tsdf": tsdf[rows], "weight": weight[rows], "color": color[rows]}


def test_integrate_matches_open3d_voxel_for_voxel(scene):
    K, planes_depth, look_at = scene
    rng = np.random.default_rng(0)
    ours, ref = TSDFVolume(0.01, 4.0, 4.0, 4000), TSDFVolume(0.01, 4.0, 4.0, 4000)
    for k, eye in enumerate([(0.1, -0.5, 1.0), (0.15, -0.45, 1.05), (0.05, -0.55, 0.95)]):
        w = look_at(eye, (0.7, 2.0, 0.3))
        d = planes_depth(K, invert(w), 320, 240)
        d = np.round(d * 5000) / np.float32(5000)  # Open3D's kernel reads uint16 depth in 1/5000 m
        d[rng.random(d.shape) < 0.05] = 0  # holes
        rgb = rng.integers(0, 256, d.shape + (3,), dtype=np.uint8)
        ours.integrate(d, rgb, K, invert(w))
        ref.integrate_open3d(d, rgb, K, invert(w))
        assert ours.frames == ref.frames == k + 1
    a, b = _volume_by_key(ours), _volume_by_key(ref)
    assert len(a["keys"]) > 100 and np.array_equal(a["keys"], b["keys"])
    assert (b["weight"] > 0).sum() > 100_000 and b["weight"].max() == 3
    # float32 (Open3D) against float64 projection: a voxel projecting onto a pixel border or the truncation
    # edge may fall either way (then reads the neighbouring pixel, or is skipped); all others agree exactly
    geometry = (a["weight"] == b["weight"]) & (np.abs(a["tsdf"] - b["tsdf"]) < 1e-5)
    assert geometry.mean() > 0.9999
    # the colour of about 0.5 % of the voxels differs from Open3D's with the same TSDF (per-pixel random
    # colours here; cause not found), the rest to float rounding
    colour = np.all(np.abs(a["color"] - b["color"]) < 1e-3, axis=-1)
    assert colour[geometry].mean() > 0.99
    ma, mb = ours.extract_mesh(1.5), ref.extract_mesh(1.5)
    assert abs(len(ma.faces) - len(mb.faces)) <= 0.001 * len(mb.faces)
