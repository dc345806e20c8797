"""Placing virtual objects on real surfaces: OBJ axis/unit conventions, pixel rays, ray hits, standing upright.

Pure numpy (arrays in, arrays out); the workspace lookups (a photo's pose and camera, the scene mesh) live in
`pipeline.placement`. Frames: `scene` is the reconstruction's frame (upright: +z is up), `object` is the OBJ
file's own coordinates. The placed object is

    scene_from_object = T(anchor) @ R_up @ Rz(yaw) @ M_options @ T(-base) @ C(obj_up, obj_units)

C converts the OBJ's axes and units to the scene's, T(-base) (only with `--anchor base`) moves the centre of the
bounding box's base to the origin, M_options is the `Placement` of --position/--rotation/--scale/--placement
(scene units, about the object's origin, as without these options), Rz(yaw) turns about up and T(anchor) stands
the origin on the anchor point (a ray-cast hit, refined on the mesh around it, or a point given in scene
coordinates). R_up takes +z to the scene's up: the identity in the upright scene frame.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..view.raycast import MeshCaster

OBJ_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
OBJ_UP = ("y", "z")
SCENE_UP = np.array([0.0, 0.0, 1.0])

# OBJ y up -> scene z up: a right-handed +90 degree turn about x, (x, y, z) -> (x, -z, y). Blender's OBJ export
# (forward -Z, up Y) maps Blender (x, y, z) to (x, z, -y), so this is its exact inverse: a model made in a z-up
# tool and exported y-up comes back with its own axes.
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class AtPixel:
    """--at PHOTO:u,v: a pixel of a reconstructed photo (COLMAP convention: top-left pixel centre at 0.5, 0.5)."""

    photo: str
    uv: tuple[float, float]

    def __str__(self) -> str:
        return f"{self.photo}:{self.uv[0]:g},{self.uv[1]:g}"


@dataclass(frozen=True)
class AtPoint:
    """--at x,y,z: a point in scene coordinates."""

    xyz: tuple[float, float, float]

    def __str__(self) -> str:
        return ",".join(f"{v:g}" for v in self.xyz)


_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def parse_at(text: str) -> AtPixel | AtPoint:
    """'PHOTO:u,v' -> AtPixel, 'x,y,z' -> AtPoint; InputError on anything else."""
    text = str(text).strip()
    m = re.fullmatch(rf"(.+):\s*({_NUM})\s*,\s*({_NUM})", text)
    if m:
        return AtPixel(m.group(1), _finite(m.groups()[1:], text))
    m = re.fullmatch(rf"({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})", text)
    if m:
        return AtPoint(_finite(m.groups(), text))
    raise InputError(
        f"--at {text!r}: expected PHOTO:u,v (a pixel of a reconstructed photo) or x,y,z (scene coordinates)"
    )


def _finite(groups, text: str) -> tuple[float, ...]:
    vals = tuple(float(g) for g in groups)
    if not all(np.isfinite(vals)):  # 1e999 reads as inf
        raise InputError(f"--at {text!r}: a coordinate is too large")
    return vals


def conventions_matrix(obj_up: str = "z", obj_units: str = "m") -> np.ndarray:
    """C (4, 4): OBJ coordinates (axes `obj_up` up, lengths in `obj_units`) -> scene axes (z up) and metres.

    obj_up "z" with units "m" is the identity (OBJ coordinates are scene coordinates).
    """
    if obj_up not in OBJ_UP:
        raise InputError(f"--obj-up must be one of {', '.join(OBJ_UP)}, got {obj_up!r}")
    if obj_units not in OBJ_UNITS:
        raise InputError(f"--obj-units must be one of {', '.join(OBJ_UNITS)}, got {obj_units!r}")
    C = np.eye(4)
    C[:3, :3] = (_Y_UP_TO_Z_UP if obj_up == "y" else np.eye(3)) * OBJ_UNITS[obj_units]
    return C


def rotation_z_to(up) -> np.ndarray:
    """R (3, 3): the smallest rotation taking +z to the unit vector `up` (3,)."""
    u = np.asarray(up, dtype=np.float64)
    u = u / np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ u)
    if c < -1.0 + 1e-12:  # upside down: half a turn about x
        return np.diag([1.0, -1.0, -1.0])
    v = np.cross(z, u)
    V = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + V + V @ V / (1.0 + c)


def standing_pose(anchor, yaw_deg: float = 0.0, up=SCENE_UP) -> np.ndarray:
    """scene_from_placed (4, 4) = T(anchor) @ R_up @ Rz(yaw): origin on `anchor` (3,), +z along `up`, turned by yaw.

    Yaw is counter-clockwise seen from above (right-handed about up), degrees.
    """
    a = np.radians(float(yaw_deg))
    Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = rotation_z_to(up) @ Rz
    T[:3, 3] = np.asarray(anchor, dtype=np.float64).reshape(3)
    return T


def base_point(bounds, conventions: np.ndarray) -> np.ndarray:
    """The centre of the bottom of an OBJ's bounding box (3,), in scene axes and units (after `conventions`).

    bounds : (2, 3) lower and upper corner, OBJ coordinates. What stands on the anchor with `--anchor base`.
    """
    lo, hi = np.asarray(bounds, dtype=np.float64)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    c = corners @ conventions[:3, :3].T + conventions[:3, 3]
    mid = (c.min(0) + c.max(0)) / 2.0
    return np.array([mid[0], mid[1], c[:, 2].min()])


def scene_from_object(
    options: np.ndarray,
    anchor=None,
    yaw_deg: float = 0.0,
    obj_up: str = "z",
    obj_units: str = "m",
    up=SCENE_UP,
    bounds=None,
) -> np.ndarray:
    """The full placement (4, 4): standing_pose(anchor or origin, yaw) @ options (4, 4) @ conventions_matrix.

    With `bounds` (2, 3) (OBJ coordinates), the base point of the bounding box (`base_point`) stands on the
    anchor instead of the OBJ's origin: T(-base) goes between the options and the conventions.
    """
    anchor = np.zeros(3) if anchor is None else anchor
    C = conventions_matrix(obj_up, obj_units)
    if bounds is not None:
        C = C.copy()
        C[:3, 3] -= base_point(bounds, C)
    return standing_pose(anchor, yaw_deg, up) @ np.asarray(options, np.float64) @ C


def pixel_in_image(uv, width: int, height: int) -> bool:
    """True when the pixel position (u, v) lies on the image (COLMAP convention: the image spans [0, W] x [0, H])."""
    u, v = float(uv[0]), float(uv[1])
    return 0.0 <= u <= width and 0.0 <= v <= height


def pixel_ray(K: np.ndarray, cam_from_world: np.ndarray, uv, dist=None) -> tuple[np.ndarray, np.ndarray]:
    """The viewing ray of pixel position `uv` (2,): origin (3,) = camera centre and unit direction (3,), world frame.

    K (3, 3) and uv share one pixel convention (COLMAP's here); dist (k1, k2, p1, p2) OpenCV radial-tangential
    distortion of the photo, undone before the ray is formed (None or zeros: a pinhole camera).
    """
    K = np.asarray(K, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64).reshape(1, 2)
    if dist is not None and np.any(np.abs(np.asarray(dist, np.float64)) > 0):
        import cv2

        # the (cx, cy) shift between pixel conventions cancels in (u - cx) / fx, so COLMAP K and uv work as they are
        # iterated to convergence: the default 5 iterations leave ~1e-5 px near the corners
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
        xy = cv2.undistortPoints(uv.reshape(1, 1, 2), K, np.asarray(dist, np.float64).ravel(), criteria=crit).reshape(2)
        d_cam = np.array([xy[0], xy[1], 1.0])
    else:
        d_cam = np.linalg.solve(K, np.array([uv[0, 0], uv[0, 1], 1.0]))
    R, t = np.asarray(cam_from_world, np.float64)[:3, :3], np.asarray(cam_from_world, np.float64)[:3, 3]
    d = R.T @ d_cam
    return -R.T @ t, d / np.linalg.norm(d)


def ray_mesh_hit(vertices: np.ndarray, faces: np.ndarray, origin, direction) -> tuple[float, np.ndarray, int] | None:
    """Nearest intersection of one ray with a triangle mesh (both sides of every face): `MeshCaster.exact_hit`.

    vertices (V, 3), faces (F, 3) int, origin (3,), direction (3,) (any length; t is in its units).
    Returns (t, point (3,), face index) of the nearest hit with t > 0, or None when the ray misses.
    """
    return MeshCaster(vertices, faces).exact_hit(origin, direction)


def refine_hit(
    vertices: np.ndarray,
    vertex_normals: np.ndarray,
    origin,
    direction,
    t_hit: float,
    hit_normal,
    radius: float,
    max_normal_deg: float = 25.0,
    min_points: int = 20,
) -> float:
    """The ray parameter t where the ray meets a quadric fitted to the mesh around its hit.

    A reconstructed mesh is noisy at the scale of a few millimetres; the surface fitted to its vertices within
    `radius` of the hit (those whose normal is within `max_normal_deg` of `hit_normal`, so a neighbouring face
    of an edge does not count) averages the noise out, and a quadric (not a plane) keeps curved surfaces.
    vertices, vertex_normals (V, 3); origin, direction (3,); returns `t_hit` when too few vertices support a
    fit or the fit moves the point further than `radius`.
    """
    o, d = np.asarray(origin, np.float64), np.asarray(direction, np.float64)
    hit = o + t_hit * d
    V = np.asarray(vertices, np.float64)
    near = np.einsum("ij,ij->i", V - hit, V - hit) <= radius * radius
    n0 = np.asarray(hit_normal, np.float64) / np.linalg.norm(hit_normal)
    near &= np.abs(np.asarray(vertex_normals, np.float64) @ n0) >= np.cos(np.radians(max_normal_deg))
    P = V[near] - hit
    if len(P) < min_points:
        return t_hit
    B = np.linalg.svd(P - P.mean(0))[2]  # rows: two tangent axes, then the normal
    L = P @ B.T
    x, y = L[:, 0], L[:, 1]
    A = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], 1)
    c = np.linalg.lstsq(A, L[:, 2], rcond=None)[0]  # local height h(x, y) above the tangent plane
    ol, dl = B @ (o - hit), B @ d
    t = t_hit
    for _ in range(20):  # Newton on g(t) = z(t) - h(x(t), y(t))
        q = ol + t * dl
        g = q[2] - c @ [q[0] ** 2, q[0] * q[1], q[1] ** 2, q[0], q[1], 1.0]
        grad = np.array([2 * c[0] * q[0] + c[1] * q[1] + c[3], c[1] * q[0] + 2 * c[2] * q[1] + c[4]])
        dg = dl[2] - grad @ dl[:2]
        if abs(dg) < 1e-12:
            return t_hit
        step = g / dg
        t -= step
        if abs(step) < 1e-12 * max(1.0, abs(t)):
            break
    return float(t) if np.isfinite(t) and abs(t - t_hit) * np.linalg.norm(d) <= radius else t_hit
