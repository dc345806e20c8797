"""The sparse TSDF volume with colour: integrate frames, raycast model depth, extract a mesh.

All of it is occlusar's own, compiled with numba, in numpy arrays: block allocation (`blocks.py`, the
blocks Open3D 0.20's `VoxelBlockGrid` allocates), the voxel update (`integrate.py`, Open3D's update), the
model raycast (`raycast.py`) and the mesh (`marching.py`, Open3D's vertices). Open3D is not imported: its
import took about 0.6 CPU s of every `fuse`'s start, its block allocation about 3 ms a frame, and its mesh
extraction 0.3 s on one core holding the GIL. The layout is the one those kernels read: tsdf, weight
(C, R, R, R) and color (C, R, R, R, 3) float32 [row, z, y, x], R = 8 voxels a block side, the TSDF as a
fraction of the truncation distance and the colour as 0-255 floats, voxel (i, j, k) = block * R + (x, y, z)
at world position (i, j, k) * voxel (metres). The arrays double when the blocks outgrow them, so the memory
follows the scene (Open3D reserved 40,000 blocks, 400 MB, up front).

Depth is float32 metres, colour uint8; poses are cam_from_world.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .blocks import BlockTable, neighbours
from .integrate import integrate_blocks
from .raycast import raycast

RES = 8
"""Voxels along a block's side."""


def _integration_K(K: np.ndarray) -> np.ndarray:
    """K for the integration kernels, which take the pixel at int(u) for a voxel projecting to u: with
    OpenCV's pixel centres at integers the nearest pixel is round(u) = int(u + 0.5), so cx, cy + 0.5.
    Without it the surface lands half a pixel off (tests/rgbd/test_tsdf.py)."""
    K_int = np.array(K, np.float64)
    K_int[:2, 2] += 0.5
    return K_int


class TSDFVolume:
    """A sparse TSDF volume with colour (voxel size in metres, truncation = `trunc_voxels` voxels);
    `block_count`: the blocks room is made for at first (it grows)."""

    def __init__(
        self, voxel_size: float = 0.01, trunc_voxels: float = 4.0, max_depth: float = 4.0, block_count: int = 4096
    ):
        self.voxel_size, self.trunc_voxels, self.max_depth = voxel_size, trunc_voxels, max_depth
        cap = max(int(block_count), 16)
        self.tsdf = np.zeros((cap, RES, RES, RES), np.float32)
        self.weight = np.zeros((cap, RES, RES, RES), np.float32)
        self.color = np.zeros((cap, RES, RES, RES, 3), np.float32)
        self.table = BlockTable(cap, self._grow)
        self.frames = 0
        self._last_blocks: np.ndarray | None = None

    def _grow(self, capacity: int) -> None:
        """Room for `capacity` blocks: the row arrays copied into larger zeroed ones (new blocks start at 0)."""
        n = self.table.n
        for name in ("tsdf", "weight", "color"):
            old = getattr(self, name)
            new = np.zeros((capacity,) + old.shape[1:], np.float32)
            new[:n] = old[:n]
            setattr(self, name, new)

    def integrate(self, depth: np.ndarray, rgb: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray) -> None:
        """Fuse depth (H, W) float32 metres and colour (H, W, 3) uint8 seen from cam_from_world (4, 4).

        The blocks within the truncation band of the readings are found and allocated (`blocks.py`), then
        their voxels updated (`integrate.integrate_blocks`)."""
        depth = np.ascontiguousarray(depth, np.float32)
        K_int = _integration_K(K)
        T = np.asarray(cam_from_world, np.float64)
        world_from_cam = np.eye(4)  # as Open3D inverts the extrinsic, before its float32 ray set-up
        world_from_cam[:3, :3] = T[:3, :3].T
        world_from_cam[:3, 3] = -T[:3, :3].T @ T[:3, 3]
        trunc = self.trunc_voxels * self.voxel_size
        rows = self.table.touch(depth, K_int, world_from_cam, trunc, self.max_depth, RES * self.voxel_size)
        keys = self.table.keys[rows]
        # the arrays are read after touch, which may have grown them
        integrate_blocks(
            rows,
            keys,
            np.zeros(len(rows), np.bool_),  # new blocks are zeros already
            self.tsdf,
            self.weight,
            self.color,
            depth,
            rgb,
            K_int,
            T,
            self.voxel_size,
            trunc,
            self.max_depth,
        )
        self._last_blocks = keys  # (M, 3) int32 block coordinates this frame touched
        self.frames += 1

    def blocks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The volume's memory in place: (keys (N, 3) int32 block coordinates of the allocated blocks,
        buf (N,) int32 their rows, tsdf, weight (capacity, R, R, R) float32 [row, z, y, x]).

        The arrays are the volume's own, valid until the next integrate (which may grow them)."""
        n = self.table.n
        return self.table.keys[:n], np.arange(n, dtype=np.int32), self.tsdf, self.weight

    def raycast_depth(
        self,
        K: np.ndarray,
        cam_from_world: np.ndarray,
        width: int,
        height: int,
        weight_threshold: float = 1.0,
        start: np.ndarray | None = None,
        span: float = np.inf,
    ) -> np.ndarray:
        """Model depth (height, width) float32 metres seen from cam_from_world; 0 where no surface.

        occlusar's own ray marcher over every active block (`raycast.py`): Open3D 0.20's ray_cast can hang
        forever on some calls, and it reads the voxel at floor(x / voxel) where integrate stores the TSDF at
        voxel corners (a half-voxel offset along each axis). K has pixel centres at integers. start: optional
        (height, width) per-ray start depths, span: how far beyond its start a ray marches (`raycast.raycast`).
        """
        if self.table.n == 0:
            return np.zeros((height, width), np.float32)
        n = self.table.n
        # the blocks the last integrated frame touched bound the rays (the model near the pose we predict
        # from, as Open3D's SLAM pipeline does); the march itself reads every block
        return raycast(
            self.table.keys[:n],
            (self.table.table_keys, self.table.table_rows),
            self.tsdf,
            self.weight,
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
            span=span,
        )

    def extract_mesh(self, weight_threshold: float = 2.0) -> FusedMesh:
        """Coloured triangle mesh (world frame) of voxels seen with more than that weight (`marching.py`)."""
        from .marching import marching_cubes

        n = self.table.n
        keys = self.table.keys[:n]
        nb = neighbours(self.table.table_keys, self.table.table_rows, keys, n)
        v, f, col = marching_cubes(self.tsdf, self.weight, self.color, keys, nb, self.voxel_size, weight_threshold)
        # the colours as Open3D's float32 [0, 1] would be read back: clipped and truncated to bytes
        rgba = np.concatenate([np.clip(col.astype(np.float64) * 255, 0, 255), np.full((len(v), 1), 255)], 1)
        return FusedMesh(v.astype(np.float64), f.astype(np.int64), rgba.astype(np.uint8))


def warm_mesh_kernels() -> None:
    """Load the mesh's compiled kernels (marching cubes, the block neighbours, the OBJ writer) from numba's
    cache by meshing an empty volume: about 0.15 s that would otherwise come after the last frame. `fuse`
    runs it on a thread during tracking, where it shares the cores rather than adding to the stage's end."""
    from .mesh_io import obj_bytes

    mesh = TSDFVolume(block_count=16).extract_mesh(1.0)
    obj_bytes(mesh.vertices, mesh.faces, mesh.rgba[:, :3] / 255.0)


class FusedMesh(NamedTuple):
    """A fused mesh: vertices (N, 3) float64 metres (world frame), faces (M, 3) int 0-based, rgba (N, 4) uint8."""

    vertices: np.ndarray
    faces: np.ndarray
    rgba: np.ndarray
