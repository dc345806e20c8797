"""TSDF fusion of depth maps into a triangle mesh (Open3D tensor VoxelBlockGrid, CPU).

The legacy ScalableTSDFVolume returned empty meshes with this Open3D build; the tensor VoxelBlockGrid
works. Its extraction weight threshold is the number of (weighted) views that must have seen a voxel.
"""

from __future__ import annotations

import logging
from typing import Iterable

import numpy as np

log = logging.getLogger(__name__)


def auto_voxel_size(depths: Iterable[np.ndarray], focal_px: float, voxel_px: float) -> float:
    """Voxel edge (world units) matching `voxel_px` pixels of footprint at the median observed depth."""
    meds = [np.median(d[d > 0]) for d in depths if np.any(d > 0)]
    if not meds:
        return 0.0
    return float(np.median(meds) / focal_px * voxel_px)


def tsdf_fuse(frames: Iterable[tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]], voxel_size: float,
              depth_max: float, trunc_voxels: float = 4.0, weight_threshold: float = 1.0):
    """Fuse (depth (H, W) float32 0=unknown, rgb (H, W, 3) uint8 or None, K (3, 3) index convention,
    cam_from_world (4, 4)) frames; returns an open3d.geometry.TriangleMesh (legacy; vertex colours in [0, 1]).
    """
    import open3d as o3d
    import open3d.core as o3c

    f32 = o3c.float32
    vbg = o3d.t.geometry.VoxelBlockGrid(attr_names=("tsdf", "weight", "color"), attr_dtypes=(f32, f32, f32),
                                        attr_channels=((1), (1), (3)), voxel_size=float(voxel_size),
                                        block_resolution=8, block_count=50000)
    for depth, rgb, K, cam_from_world in frames:
        if not np.any(depth > 0):
            continue
        d = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth, np.float32)))
        Kt = o3c.Tensor(np.asarray(K, np.float64))
        Tt = o3c.Tensor(np.asarray(cam_from_world, np.float64))
        blocks = vbg.compute_unique_block_coordinates(d, Kt, Tt, 1.0, depth_max, trunc_voxels)
        if rgb is None:
            vbg.integrate(blocks, d, Kt, Tt, 1.0, depth_max, trunc_voxels)
        else:
            c = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(rgb, np.float32) / 255.0))
            vbg.integrate(blocks, d, c, Kt, Kt, Tt, 1.0, depth_max, trunc_voxels)
    mesh = vbg.extract_triangle_mesh(weight_threshold=float(weight_threshold)).to_legacy()
    return mesh
