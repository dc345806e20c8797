"""Exact depth by ray casting through pixel centres (Open3D BVH), for ground-truth depth and masks."""

from __future__ import annotations

import numpy as np


class DepthCaster:
    """Ray caster of one triangle mesh: depth (H, W) along the optical axis at the pixel centres.

    Pixel centres follow COLMAP's convention: pixel (row r, col c) is at (c + 0.5, r + 0.5) in K.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        import open3d as o3d

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                                 o3d.core.Tensor(np.asarray(faces, np.uint32)))
        self._grid: dict = {}

    def _rays_cam(self, K: np.ndarray, width: int, height: int) -> np.ndarray:
        key = (width, height, *np.asarray(K).ravel().round(9))
        if key not in self._grid:
            u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
            pix = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3)
            self._grid = {key: (pix @ np.linalg.inv(K).T).astype(np.float32)}  # z component 1: t_hit is the depth
        return self._grid[key]

    def rays(self, K: np.ndarray, cam_from_world: np.ndarray, width: int, height: int):
        """Open3D ray tensor (H*W, 6) float32 of a camera: origin and direction (z = 1 in the camera frame)."""
        R, t = cam_from_world[:3, :3].astype(np.float32), cam_from_world[:3, 3]
        d_cam = self._rays_cam(K, width, height)
        rays = np.empty((len(d_cam), 6), np.float32)
        rays[:, :3] = (-R.T.astype(np.float64) @ t).astype(np.float32)
        np.matmul(d_cam, R, out=rays[:, 3:])  # rows: R^T d
        return self._o3d.core.Tensor(rays)

    def cast(self, rays, width: int, height: int) -> np.ndarray:
        """Depth (H, W) float32 of rays from `rays` (0 where nothing is hit)."""
        t_hit = self.scene.cast_rays(rays)["t_hit"].numpy()
        t_hit[~np.isfinite(t_hit)] = 0
        return t_hit.reshape(height, width)

    def depth(self, K: np.ndarray, cam_from_world: np.ndarray, width: int, height: int) -> np.ndarray:
        """Depth (H, W) float32 metres along the optical axis, 0 where the ray hits nothing."""
        return self.cast(self.rays(K, cam_from_world, width, height), width, height)
