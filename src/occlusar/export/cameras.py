"""Camera and axis conventions of the tools occlusar exports to, converted from occlusar's in one place.

occlusar: world = the scene frame (z up; metres with a marker or control points), poses `world_from_cam`
with OpenCV camera axes (x right, y down, z forward), intrinsics in COLMAP's pixel convention (the image
spans [0, W] x [0, H], the top-left pixel's centre at (0.5, 0.5)).

- Blender: world z up, as the scene frame (no axis change); cameras look along their local -z with +y up
  (OpenGL axes). Lens: focal length in mm over a sensor width, principal point offset as lens shift, a
  non-square pixel (fx != fy) as the render's pixel aspect. Blender's pixel grid is COLMAP's.
- glTF and Nuke: world +y up, so scene (x, y, z) -> (x, z, -y); cameras with OpenGL axes.
- Nuke's .chan: rotation order ZXY (Nuke's default), degrees, and the vertical field of view.
- nerfstudio's transforms.json: camera-to-world with OpenGL axes, intrinsics in pixels, pixel centres at
  +0.5 like COLMAP's (its rays go through pixel index + 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..camera import Camera
from ..geometry import opengl_from_opencv_pose

Y_UP_FROM_Z_UP = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
"""(4, 4) scene (z up) -> y-up world (glTF, Nuke): (x, y, z) -> (x, z, -y), a -90 degree turn about x; the
inverse of `render.placement`'s y-up-to-z-up OBJ convention, so y-up tools see the scene upright."""

DEFAULT_SENSOR_MM = 36.0
"""Sensor width written when the real one is unknown (full frame); only the ratio lens / sensor matters."""


def gl_world_from_cam(world_from_cam: np.ndarray) -> np.ndarray:
    """(..., 4, 4) world_from_cam with OpenCV camera axes -> the same camera with OpenGL axes (Blender, glTF)."""
    return opengl_from_opencv_pose(world_from_cam)


def y_up_world_from_cam(world_from_cam: np.ndarray) -> np.ndarray:
    """(4, 4) camera-to-world of a y-up tool (glTF, Nuke): OpenGL camera axes, world turned y up."""
    return Y_UP_FROM_Z_UP @ gl_world_from_cam(world_from_cam)


def scene_world_from_cam_of_y_up(y_up_world_from_cam_gl: np.ndarray) -> np.ndarray:
    """The inverse of `y_up_world_from_cam`: a y-up tool's camera (OpenGL axes) -> scene world_from_cam
    with OpenCV axes."""
    return np.linalg.inv(Y_UP_FROM_Z_UP) @ gl_world_from_cam(y_up_world_from_cam_gl)


@dataclass(frozen=True)
class BlenderLens:
    """Blender camera and render settings that reproduce a pinhole camera exactly.

    Blender (horizontal sensor fit) maps the view plane so that fx = lens / sensor_width * W; a pixel is
    pixel_aspect_y / pixel_aspect_x times taller than wide, so fy = fx * aspect_x / aspect_y; the lens shift
    moves the principal point by shift * W pixels (both axes in units of the image width).
    """

    lens_mm: float
    sensor_width_mm: float
    shift_x: float
    shift_y: float
    pixel_aspect_x: float
    pixel_aspect_y: float
    width: int
    height: int


def blender_lens(camera: Camera, sensor_width_mm: float = DEFAULT_SENSOR_MM) -> BlenderLens:
    """The Blender settings of `camera` (its size must be known); horizontal sensor fit."""
    W, H = camera.size
    # a positive shift moves the view window right / up, so the optical axis shows left of / below the centre
    ycor = camera.fx / camera.fy  # pixel height / pixel width in view-plane units = aspect_y / aspect_x
    ax, ay = (1.0, ycor) if ycor >= 1.0 else (1.0 / ycor, 1.0)  # Blender wants both >= 1
    return BlenderLens(
        lens_mm=camera.fx * sensor_width_mm / W,
        sensor_width_mm=sensor_width_mm,
        shift_x=(W / 2.0 - camera.cx) / W,
        shift_y=(camera.cy - H / 2.0) * ycor / W,
        pixel_aspect_x=ax,
        pixel_aspect_y=ay,
        width=int(W),
        height=int(H),
    )


def vertical_fov_deg(camera: Camera) -> float:
    """Vertical field of view (degrees) of the image height at fy (the principal point's offset aside)."""
    return float(np.degrees(2.0 * np.arctan2(camera.height / 2.0, camera.fy)))


def euler_zxy_deg(R: np.ndarray) -> tuple[float, float, float]:
    """(rx, ry, rz) degrees of a rotation (3, 3) in Nuke's default order ZXY: R = Ry(ry) @ Rx(rx) @ Rz(rz)
    (z applied first; Blender's 'ZXY' Euler mode is the same)."""
    rz, rx, ry = Rotation.from_matrix(R).as_euler("zxy", degrees=True)  # extrinsic z, then x, then y
    return float(rx), float(ry), float(rz)


def R_from_euler_zxy_deg(rx: float, ry: float, rz: float) -> np.ndarray:
    """The inverse of `euler_zxy_deg`: (3, 3) Ry(ry) @ Rx(rx) @ Rz(rz)."""
    return Rotation.from_euler("zxy", [rz, rx, ry], degrees=True).as_matrix()


def unwrap_degrees(angles: np.ndarray) -> np.ndarray:
    """(N, 3) Euler angles with 360-degree jumps between consecutive rows removed (smooth curves in an
    animation editor; the rotations are unchanged)."""
    a = np.asarray(angles, np.float64)
    return np.degrees(np.unwrap(np.radians(a), axis=0)) if len(a) else a
