"""From a click in the page to a point on the scene mesh, with composite's own geometry.

The page sends the click's viewing ray (scene frame); the hit is `render.placement.ray_mesh_hit` on the
full scene mesh and `refine_hit` on a patch of SURFACE_FIT_PX view pixels around it, as `--at PHOTO:u,v` does
for a photo pixel. While the view looks through a photo, the ray is that photo's pixel (`photo_pixel`), and
the object is placed through `composite.placement.anchor_point`, the very code of `--at PHOTO:u,v`.
"""

from __future__ import annotations

import math

import numpy as np

from ..composite.placement import SURFACE_FIT_PX
from ..render.placement import pixel_in_image, ray_mesh_hit, refine_hit


def view_focal_px(fov_y: float, height_px: int) -> float:
    """Focal length in pixels of a view with vertical field of view `fov_y` (radians) `height_px` tall."""
    return 0.5 * float(height_px) / math.tan(0.5 * float(fov_y))


def surface_point(mesh, origin, direction, focal_px: float) -> np.ndarray | None:
    """The refined scene point (3,) where the ray (origin (3,), direction (3,), scene frame) meets `mesh`
    (trimesh.Trimesh), or None when it misses. `focal_px` sets the refinement patch as for a photo."""

    o = np.asarray(origin, np.float64)
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    hit = ray_mesh_hit(np.asarray(mesh.vertices), np.asarray(mesh.faces), o, d)
    if hit is None:
        return None
    t_hit, _, face = hit
    t = refine_hit(
        mesh.vertices, mesh.vertex_normals, o, d, t_hit, mesh.face_normals[face], t_hit * SURFACE_FIT_PX / focal_px
    )
    return o + t * d


def drop_point(mesh, point, up=(0.0, 0.0, 1.0), lift: float = 1e-3) -> np.ndarray | None:
    """The first surface straight below `point` (3,) (from `lift` above it, along -up), or None."""
    u = np.asarray(up, np.float64)
    o = np.asarray(point, np.float64) + lift * u
    hit = ray_mesh_hit(np.asarray(mesh.vertices), np.asarray(mesh.faces), o, -u)
    return None if hit is None else hit[1]


def photo_pixel(camera, world_from_cam: np.ndarray, origin, direction) -> tuple[float, float] | None:
    """The pixel (u, v) of a photo (COLMAP convention, working-copy size) whose viewing ray is the given ray
    from the photo's centre, or None when the ray does not start there or leaves the photo."""
    import cv2

    c = np.asarray(world_from_cam, np.float64)[:3, 3]
    o = np.asarray(origin, np.float64)
    scale = max(1.0, float(np.linalg.norm(c)))
    if np.linalg.norm(o - c) > 1e-6 * scale:
        return None
    R = np.asarray(world_from_cam, np.float64)[:3, :3]
    d_cam = R.T @ np.asarray(direction, np.float64)
    if d_cam[2] <= 0:
        return None
    uv = cv2.projectPoints(d_cam.reshape(1, 1, 3), np.zeros(3), np.zeros(3), camera.K_colmap, camera.dist_array)[
        0
    ].reshape(2)
    if not pixel_in_image(uv, camera.width, camera.height):
        return None
    return float(uv[0]), float(uv[1])
