"""Poses, conventions and alignment.

Conventions: poses are 4x4 float64 matrices named by direction. `cam_from_world` maps world points
into the camera frame (pycolmap's `Image.cam_from_world`); `world_from_cam` is its inverse (camera
centre in the last column). Camera axes are OpenCV's (x right, y down, z forward) everywhere except
inside the renderer, which converts with `opengl_from_opencv_pose` (the only place the flip lives).
"""

from __future__ import annotations

import math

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
    """Unit quaternion (x, y, z, w) (4,) of a rotation matrix (3, 3).

    scipy's `Rotation.from_matrix(R).as_quat()` to the bit, without importing scipy (its import holds the
    GIL for about half a CPU second, at the end of every run that writes poses): a matrix whose Gram matrix
    is not the identity (scipy's test: within 1e-12, diagonal 1e-5 more) is first replaced by the nearest
    orthogonal one (U V^T of its SVD); then the largest of the diagonal and the trace picks the formula
    (Shepperd's, no cancellation near 180 degrees), evaluated in scipy's order of operations; then the norm
    divides it out. ValueError for a matrix of determinant <= 0, as scipy."""
    M = np.array(R, dtype=np.float64)
    if M.shape != (3, 3):
        raise ValueError(f"expected a (3, 3) rotation matrix, got shape {M.shape}")
    if not np.linalg.det(M) > 0:
        raise ValueError(f"Non-positive determinant (left-handed or null coordinate frame) in rotation matrix: {M}")
    if not np.all(np.isclose(M @ M.T, np.eye(3), atol=1e-12)):
        U, _, Vt = np.linalg.svd(M, full_matrices=False)
        M = U @ Vt
    m = M.tolist()  # Python floats: IEEE doubles, the arithmetic below as scipy's compiled loop does it
    trace = m[0][0] + m[1][1] + m[2][2]
    decision = (m[0][0], m[1][1], m[2][2], trace)
    choice = 0
    for c in (1, 2, 3):  # the first largest, as argmax
        if decision[c] > decision[choice]:
            choice = c
    q = [0.0, 0.0, 0.0, 0.0]
    if choice != 3:
        i = choice
        j = (i + 1) % 3
        k = (j + 1) % 3
        q[i] = 1 - trace + 2 * m[i][i]
        q[j] = m[j][i] + m[i][j]
        q[k] = m[k][i] + m[i][k]
        q[3] = m[k][j] - m[j][k]
    else:
        q[0] = m[2][1] - m[1][2]
        q[1] = m[0][2] - m[2][0]
        q[2] = m[1][0] - m[0][1]
        q[3] = 1 + trace
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return np.array([v / norm for v in q])


def R_from_quat_xyzw(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (x, y, z, w) (4,), normalised first.

    scipy's `Rotation.from_quat(q).as_matrix()` to the bit, without importing scipy (see `quat_xyzw_from_R`);
    ValueError for a quaternion of norm 0 or not finite."""
    a = np.asarray(q, dtype=np.float64)
    if a.shape != (4,):
        raise ValueError(f"expected a quaternion of 4 values, got shape {a.shape}")
    x, y, z, w = a.tolist()
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not (norm > 0 and math.isfinite(norm)):
        raise ValueError(f"quaternion {a} has no direction (norm {norm})")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return np.array(
        [
            [x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw)],
            [2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw)],
            [2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2],
        ]
    )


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
