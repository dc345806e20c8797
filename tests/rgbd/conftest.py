"""Analytic RGB-D test scenes: depth of a few planes seen by a pinhole camera, no renderer needed."""

import numpy as np
import pytest

from occlusar.geometry import world_from_cam_looking_at

K_TEST = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])


def planes_depth(
    K: np.ndarray,
    cam_from_world: np.ndarray,
    width: int,
    height: int,
    planes=((0, 0, 1, 0.0), (0, -1, 0, 2.0), (-1, 0, 0, 0.9), (1, 0, 0, 1.5)),
) -> np.ndarray:
    """Z-depth (H, W) of the nearest of planes n.x + d = 0 (world frame) in front of the camera."""
    world_from_cam = np.linalg.inv(cam_from_world)
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    rays_c = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # z = 1
    rays_w = rays_c @ world_from_cam[:3, :3].T
    o = world_from_cam[:3, 3]
    best = np.full((height, width), np.inf)
    for nx, ny, nz, d in planes:
        n = np.array([nx, ny, nz], float)
        denom = rays_w @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -(o @ n + d) / denom
        t[~np.isfinite(t) | (t <= 0.05)] = np.inf
        best = np.minimum(best, t)
    best[~np.isfinite(best)] = 0
    return best.astype(np.float32)


@pytest.fixture
def scene():
    """(K, planes_depth, world_from_cam_looking_at) for building analytic depth maps of a room corner."""
    return K_TEST, planes_depth, world_from_cam_looking_at
