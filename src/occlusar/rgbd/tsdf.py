"""TSDF fusion with open3d's tensor VoxelBlockGrid: integrate frames, raycast model depth, extract a mesh.

Block allocation and mesh extraction are Open3D's; the voxel update (`integrate.py`) and the model raycast
(`raycast.py`) are occlusar's own kernels over Open3D's memory.

The legacy ScalableTSDFVolume returned empty meshes with open3d 0.20 here; the tensor VoxelBlockGrid works.
Depth is float32 metres, colour uint8 (stored as 0-255 floats, as Open3D's uint8 kernel does); poses are
cam_from_world.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .integrate import integrate_blocks
from .raycast import block_table, raycast

DEPTH_UNITS = 5000.0
"""Depth units per metre of the uint16 depth handed to Open3D's own integration (`integrate_open3d`)."""


def _integration_K(K: np.ndarray) -> np.ndarray:
    """K for the integration kernels, which take the pixel at int(u) for a voxel projecting to u: with
    OpenCV's pixel centres at integers the nearest pixel is round(u) = int(u + 0.5), so cx, cy + 0.5.
    Without it the surface lands half a pixel off (tests/rgbd/test_tsdf.py)."""
    K_int = np.array(K, np.float64)
    K_int[:2, 2] += 0.5
    return K_int


class TSDFVolume:
    """A sparse TSDF volume with colour (voxel size in metres, truncation = `trunc_voxels` voxels)."""

    def __init__(
        self, voxel_size: float = 0.01, trunc_voxels: float = 4.0, max_depth: float = 4.0, block_count: int = 40000
    ):
        from ..mesh.open3d_import import open3d

        o3d = open3d()  # without open3d.visualization (dash, plotly: about 0.9 CPU s of the start)
        o3c = o3d.core
        self.o3d, self.o3c = o3d, o3c
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # range-map reallocation chatter
        self.device = o3c.Device("CPU:0")
        self.voxel_size, self.trunc_voxels, self.max_depth = voxel_size, trunc_voxels, max_depth
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"),
            attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=((1), (1), (3)),
            voxel_size=voxel_size,
            block_resolution=8,
            block_count=block_count,
            device=self.device,
        )
        self.frames = 0
        self._last_blocks: np.ndarray | None = None

    def _tensors(self, K: np.ndarray, cam_from_world: np.ndarray):
        o3c = self.o3c
        return o3c.Tensor(np.asarray(K, np.float64)), o3c.Tensor(np.asarray(cam_from_world, np.float64))

    def integrate(self, depth: np.ndarray, rgb: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray) -> None:
        """Fuse depth (H, W) float32 metres and colour (H, W, 3) uint8 seen from cam_from_world (4, 4).

        Open3D finds and allocates the blocks within the truncation band of the readings; the voxels are
        updated by `integrate.integrate_blocks` (Open3D's update, in a fifth of its time)."""
        o3d, o3c = self.o3d, self.o3c
        depth = np.ascontiguousarray(depth, np.float32)
        K_int = _integration_K(K)
        intr, extr = self._tensors(K_int, cam_from_world)
        d = o3d.t.geometry.Image(o3c.Tensor(depth))
        blocks = self.grid.compute_unique_block_coordinates(d, intr, extr, 1.0, self.max_depth, self.trunc_voxels)
        hashmap = self.grid.hashmap()
        _, added = hashmap.activate(blocks)
        rows, _ = hashmap.find(blocks)
        keys = blocks.numpy()
        # the attribute views are taken after activate, which may have reallocated the buffers
        integrate_blocks(
            rows.numpy(),
            keys,
            added.numpy(),
            self.grid.attribute("tsdf").numpy()[..., 0],
            self.grid.attribute("weight").numpy()[..., 0],
            self.grid.attribute("color").numpy(),
            depth,
            rgb,
            K_int,
            cam_from_world,
            self.voxel_size,
            self.trunc_voxels * self.voxel_size,
            self.max_depth,
        )
        self._last_blocks = keys.copy()  # (M, 3) int32 block coordinates this frame touched
        self.frames += 1

    def integrate_open3d(self, depth: np.ndarray, rgb: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray) -> None:
        """`integrate` by Open3D's own kernel (uint16 depth in 1/5000 m, uint8 colour): the reference it matches."""
        o3d, o3c = self.o3d, self.o3c
        intr, extr = self._tensors(_integration_K(K), cam_from_world)
        d = o3d.t.geometry.Image(o3c.Tensor(np.clip(depth * DEPTH_UNITS + 0.5, 0, 65535).astype(np.uint16)))
        c = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(rgb, np.uint8)))
        blocks = self.grid.compute_unique_block_coordinates(
            d, intr, extr, DEPTH_UNITS, self.max_depth, self.trunc_voxels
        )
        self.grid.integrate(blocks, d, c, intr, intr, extr, DEPTH_UNITS, self.max_depth, self.trunc_voxels)
        self._last_blocks = blocks.numpy().copy()
        self.frames += 1

    def blocks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The volume's memory, read in place: (keys (N, 3) int32 block coordinates of the active blocks,
        buf (N,) int32 their rows, tsdf, weight (capacity, R, R, R) float32 [row, z, y, x]).

        The arrays are views of Open3D's buffers, valid until the next integrate (which may reallocate them).
        """
        hashmap = self.grid.hashmap()
        buf = hashmap.active_buf_indices().numpy().astype(np.int32)
        keys = hashmap.key_tensor().numpy()[buf]
        tsdf = self.grid.attribute("tsdf").numpy()[..., 0]
        weight = self.grid.attribute("weight").numpy()[..., 0]
        return keys, buf, tsdf, weight

    def raycast_depth(
        self,
        K: np.ndarray,
        cam_from_world: np.ndarray,
        width: int,
        height: int,
        weight_threshold: float = 1.0,
        start: np.ndarray | None = None,
    ) -> np.ndarray:
        """Model depth (height, width) float32 metres seen from cam_from_world; 0 where no surface.

        occlusar's own ray marcher over every active block (`raycast.py`): Open3D 0.20's ray_cast can hang
        forever on some calls, and it reads the voxel at floor(x / voxel) where integrate stores the TSDF at
        voxel corners (a half-voxel offset along each axis). K has pixel centres at integers. start: optional
        (height, width) per-ray start depths (`raycast.raycast`).
        """
        keys, buf, tsdf, weight = self.blocks()
        if len(buf) == 0:
            return np.zeros((height, width), np.float32)
        # the blocks the last integrated frame touched bound the rays (the model near the pose we predict
        # from, as Open3D's SLAM pipeline does); the march itself reads every block
        return raycast(
            keys,
            block_table(keys, buf),
            tsdf,
            weight,
            self.voxel_size,
            self.trunc_voxels * self.voxel_size,
            K,
            cam_from_world,
            width,
            height,
            0.05,
            self.max_depth,
            weight_threshold,
            range_keys=self._last_blocks,
            start=start,
        )

    def extract_mesh(self, weight_threshold: float = 2.0) -> FusedMesh:
        """Coloured triangle mesh (world frame) of voxels seen with at least that weight."""
        m = self.grid.extract_triangle_mesh(weight_threshold=weight_threshold)
        # read the tensors in place: to_legacy() copied them into Eigen vectors (50 ms of the fr1_rpy mesh);
        # the same values as its float64 arrays
        v = m.vertex.positions.numpy().astype(np.float64)
        f = m.triangle.indices.numpy().astype(np.int64) if "indices" in m.triangle else np.zeros((0, 3), np.int64)
        col = m.vertex.colors.numpy().astype(np.float64) if "colors" in m.vertex else np.full((len(v), 3), 0.7)
        rgba = np.concatenate([np.clip(col * 255, 0, 255), np.full((len(v), 1), 255)], 1).astype(np.uint8)
        return FusedMesh(v, f, rgba)


class FusedMesh(NamedTuple):
    """A fused mesh: vertices (N, 3) float64 metres (world frame), faces (M, 3) int 0-based, rgba (N, 4) uint8."""

    vertices: np.ndarray
    faces: np.ndarray
    rgba: np.ndarray
