"""Poses, conventions and alignment.

Conventions: poses are 4x4 float64 matrices named by direction. `cam_from_world` maps world points
into the camera frame (pycolmap's `Image.cam_from_world`); `world_from_cam` is its inverse (camera
centre in the last column). Camera axes are OpenCV's (x right, y down, z forward) everywhere except
inside the renderer, which converts with `opengl_from_opencv_pose` (the only place the flip lives).
"""

from __future__ import annotations

import numpy as np

# OpenCV camera axes (x right, y down, z forward) -> OpenGL camera axes (x right, y up, z backward).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def se3(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 rigid transform from R (3, 3) and t (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t).reshape(3)
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform."""
    R, t = T[:3, :3], T[:3, 3]
    return se3(R.T, -R.T @ t)


def opengl_from_opencv_pose(world_from_cam_cv: np.ndarray) -> np.ndarray:
    """world_from_cam with OpenCV camera axes -> world_from_cam with OpenGL axes (pyrender's camera pose).

    This is the one place the OpenCV<->OpenGL axis flip lives: y and z of the camera frame change sign.
    """
    return np.asarray(world_from_cam_cv, dtype=np.float64) @ _CV_TO_GL


def world_from_cam_looking_at(center, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """world_from_cam (4, 4) of a camera at `center` (3,) looking at `target` (3,); OpenCV axes, `up` = world up.

    The camera's y axis (down in the image) points away from `up`.
    """
    c, t = np.asarray(center, float), np.asarray(target, float)
    z = (t - c) / np.linalg.norm(t - c)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = c
    return T


def cam_from_world_looking_at(center, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """cam_from_world (4, 4): the inverse of `world_from_cam_looking_at`."""
    return invert(world_from_cam_looking_at(center, target, up))


def camera_center(cam_from_world: np.ndarray) -> np.ndarray:
    """Camera centre (3,) in the world frame."""
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    return -R.T @ t


def quat_xyzw_from_R(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix (3, 3)."""
    from scipy.spatial.transform import Rotation  # scipy.spatial: over a second of a command's start-up

    return Rotation.from_matrix(R).as_quat()


def R_from_quat_xyzw(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (x, y, z, w)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q).as_matrix()


def project(K: np.ndarray, cam_from_world: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points (N, 3) to pixels (N, 2); also returns their camera depths z (N,)."""
    Xc = points @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    z = Xc[:, 2]
    uv = (Xc @ K.T)[:, :2] / z[:, None]
    return uv, z


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix in degrees."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def rotation_error_deg(R_est: np.ndarray, R_true: np.ndarray) -> float:
    """Angle of R_est R_true^T in degrees."""
    return rotation_angle_deg(R_est @ R_true.T)


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity (s, R, t) minimising ||dst - (s R src + t)||^2 over points src, dst: (N, 3), N >= 3."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    var_s = (xs**2).sum() / len(src)
    s = float(np.trace(np.diag(D) @ S) / var_s) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return s, R, t


def apply_similarity_to_cam_from_world(
    cam_from_world: np.ndarray, s: float, R: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Express a camera pose in the frame X' = s R X + t (e.g. a reconstruction aligned to the truth)."""
    Rc, tc = cam_from_world[:3, :3], cam_from_world[:3, 3]
    R_new = Rc @ R.T
    t_new = s * tc - R_new @ t
    return se3(R_new, t_new)
