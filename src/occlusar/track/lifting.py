"""Lifting image points onto the scene mesh: the ray through each pixel cast onto it (`view.raycast.MeshCaster`).

A feature seen in a video frame whose 3D point is unknown gets it from the mesh at the frame's pose: the ray
through the pixel is cast onto the mesh and the first hit is the point. Lifted points are mesh-anchored (not
triangulated from the video), so PnP against them cannot drift away from the model. Points where the surface
is not a clean plane around the hit (depth discontinuities, silhouettes, grazing views) are rejected, since
a small pose error there moves the hit far along the surface.

How to call it (pixels are OpenCV's, top-left pixel centre at (0, 0), as the tracker and cv2 use)::

    from occlusar.track.lifting import lift_points, LiftConfig
    from occlusar.view.raycast import MeshCaster
    caster = MeshCaster.from_trimesh(mesh)               # or MeshCaster(vertices (V, 3), faces (F, 3))
    X, valid = lift_points(caster, camera, cam_from_world, xy)   # xy (N, 2) -> X (N, 3) world, valid (N,) bool

`camera` is an `occlusar.camera.Camera` with its size (distortion is undone before casting);
`cam_from_world` (4, 4) OpenCV axes, in the mesh's frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..view.raycast import MeshCaster, camera_rays


@dataclass(frozen=True)
class LiftConfig:
    """Outlier control of lifted points."""

    probe_px: float = 3.0
    """The 4 neighbour rays are cast this many pixels left, right, above and below the point."""
    plane_tol: float = 0.004
    """Neighbour hits must lie within this fraction of the depth from the point's tangent plane (else a
    depth discontinuity or a curved/creased surface)."""
    max_incidence_deg: float = 75.0
    """Largest angle between the ray and the surface normal (grazing views move the hit far per pixel)."""
    min_depth: float = 1e-3
    """Hits nearer than this (world units) are rejected."""


def lift_points(
    caster: MeshCaster, camera: Camera, cam_from_world: np.ndarray, xy: np.ndarray, cfg: LiftConfig = LiftConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """3D points of the mesh seen at OpenCV pixels xy (N, 2) by a camera at `cam_from_world` (4, 4).

    Returns X (N, 3) float64 world frame (nan where invalid) and valid (N,) bool: a hit, not grazing
    (`max_incidence_deg`), and the 4 neighbour rays `probe_px` away hit the same tangent plane within
    `plane_tol` x depth (so no depth discontinuity, silhouette or crease lies under the point).
    """
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    n = len(xy)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0, bool)
    r = cfg.probe_px
    offs = np.array([[0, 0], [-r, 0], [r, 0], [0, -r], [0, r]])
    probe = (xy[None, :, :] + offs[:, None, :]).reshape(-1, 2)  # 5 rays per point: centre first
    rays = camera_rays(camera, probe)
    z, nrm = caster.depth_at(camera, cam_from_world, probe)
    P = rays * z[:, None]  # camera-frame hits (5N, 3)
    P, z, nrm, rays = P.reshape(5, n, 3), z.reshape(5, n), nrm.reshape(5, n, 3), rays.reshape(5, n, 3)
    p0, n0, d0 = P[0], nrm[0], rays[0] / np.linalg.norm(rays[0], axis=1, keepdims=True)
    valid = (z > cfg.min_depth).all(0)
    cos_inc = np.abs(np.sum(n0 * d0, axis=1))
    valid &= cos_inc >= np.cos(np.radians(cfg.max_incidence_deg))
    off_plane = np.abs(np.einsum("knj,nj->kn", P[1:] - p0[None], n0))  # (4, N)
    valid &= (off_plane <= cfg.plane_tol * np.maximum(z[0], cfg.min_depth)).all(0)
    wfc_R, c = cam_from_world[:3, :3].T, -cam_from_world[:3, :3].T @ cam_from_world[:3, 3]
    X = p0 @ wfc_R.T + c
    X[~valid] = np.nan
    return X, valid
