"""Fusion of exact depth maps of a known plane: TSDF and Poisson both return the plane."""

import numpy as np
import pytest

from occlusar.dense.depth import depth_normals
from occlusar.geometry import se3
from occlusar.mesh.fusion import fused_points, poisson_mesh, tsdf_fuse

W, H = 120, 90
K = np.array([[100.0, 0, 59.5], [0, 100.0, 44.5], [0, 0, 1]])


def _frames():
    """Three cameras at z = 0 looking at the plane z = 2 (a box-free wall)."""
    frames = []
    for x in (-0.2, 0.0, 0.2):
        depth = np.full((H, W), 2.0, np.float32)
        rgb = np.full((H, W, 3), 200, np.uint8)
        frames.append((depth, rgb, K, se3(np.eye(3), np.array([-x, 0.0, 0.0]))))
    return frames


@pytest.mark.parametrize("method", ["tsdf", "poisson"])
def test_fusion_recovers_a_plane(method):
    frames = _frames()
    voxel = 0.02
    if method == "tsdf":
        mesh = tsdf_fuse(frames, voxel, depth_max=5.0, weight_threshold=1.0)
    else:
        cloud = fused_points(frames, [depth_normals(f[0], K) for f in frames], voxel)
        mesh = poisson_mesh(cloud, voxel, depth=7, trim_voxels=3.0)
    V = np.asarray(mesh.vertices)
    assert len(mesh.triangles) > 100
    assert np.abs(V[:, 2] - 2.0).max() < 0.5 * voxel + 1e-3
    # the fused plane spans what the cameras see: about 2.4 x 1.8 m at 2 m, plus the baseline
    assert V[:, 0].max() - V[:, 0].min() > 2.0
    assert mesh.has_vertex_colors()
    assert np.allclose(np.asarray(mesh.vertex_colors).mean(0), 200 / 255, atol=0.02)
