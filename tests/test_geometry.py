import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occlusar.geometry import (
    R_from_quat_xyzw,
    apply_similarity_to_cam_from_world,
    camera_center,
    invert,
    project,
    quat_xyzw_from_R,
    rotation_error_deg,
    se3,
    umeyama,
)


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(20, 3))
    R = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix()
    Y = 2.5 * X @ R.T + [1, 2, 3]
    s, R2, t = umeyama(X, Y)
    assert abs(s - 2.5) < 1e-9 and rotation_error_deg(R2, R) < 1e-6 and np.allclose(t, [1, 2, 3])


def test_rotation_error_known_angle():
    R = Rotation.from_euler("z", 7, degrees=True).as_matrix()
    assert abs(rotation_error_deg(R, np.eye(3)) - 7) < 1e-9


def test_similarity_moves_cameras_consistently():
    rng = np.random.default_rng(1)
    cam_from_world = se3(Rotation.random(random_state=2).as_matrix(), [0.1, 0.2, 3])
    X = rng.normal(size=(5, 3))
    K = np.array([[500, 0, 320], [0, 500, 240], [0, 0, 1.0]])
    uv, _ = project(K, cam_from_world, X)
    s, R, t = 3.0, Rotation.random(random_state=3).as_matrix(), np.array([1.0, -2, 0.5])
    T2 = apply_similarity_to_cam_from_world(cam_from_world, s, R, t)
    uv2, _ = project(K, T2, s * X @ R.T + t)
    assert np.allclose(uv, uv2)
    assert np.allclose(camera_center(T2), s * R @ camera_center(cam_from_world) + t)


def test_looking_at_directions_and_axes():
    from occlusar.geometry import cam_from_world_looking_at, world_from_cam_looking_at

    T = world_from_cam_looking_at([0.0, -3.0, 1.0], [0.0, 0.0, 1.0])
    assert np.allclose(T[:3, 3], [0, -3, 1]) and np.allclose(T[:3, 2], [0, 1, 0])  # z forward
    assert np.allclose(T[:3, 1], [0, 0, -1])  # y down (world z up)
    assert np.allclose(cam_from_world_looking_at([0.0, -3.0, 1.0], [0.0, 0.0, 1.0]), invert(T))
    K = np.array([[500, 0, 320], [0, 500, 240], [0, 0, 1.0]])
    uv, z = project(K, invert(T), np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.5]]))
    assert np.allclose(uv[0], [320, 240]) and z[0] == 3.0 and uv[1][1] < 240  # higher in the world = up


def _quaternion_cases():
    """Random rotations, rotations near and at 180 degrees (where the trace formula cancels), near the
    identity, slightly non-orthogonal matrices (scipy orthogonalises them first)."""
    rng = np.random.default_rng(7)
    out = list(Rotation.random(300, random_state=8).as_matrix())
    for _ in range(200):
        ax = rng.normal(size=3)
        ax /= np.linalg.norm(ax)
        out.append(Rotation.from_rotvec(ax * (np.pi - 10 ** rng.uniform(-12, -1))).as_matrix())
        out.append(Rotation.from_rotvec(ax * np.pi).as_matrix())
        out.append(Rotation.from_rotvec(ax * 10 ** rng.uniform(-14, -2)).as_matrix())
    out += [Rotation.from_rotvec(e * np.pi).as_matrix() for e in np.eye(3)] + [np.eye(3)]
    out += [R + rng.normal(scale=1e-6, size=(3, 3)) for R in Rotation.random(50, random_state=9).as_matrix()]
    return out


def test_quaternions_equal_scipys_to_the_bit():
    cases = _quaternion_cases()
    for R in cases:
        q = quat_xyzw_from_R(R)
        assert np.array_equal(q, Rotation.from_matrix(R).as_quat()), R
        assert np.array_equal(R_from_quat_xyzw(q), Rotation.from_quat(q).as_matrix()), q
    rng = np.random.default_rng(10)
    for q in rng.normal(size=(300, 4)) * 10 ** rng.uniform(-3, 3, size=(300, 1)):  # not normalised
        assert np.array_equal(R_from_quat_xyzw(q), Rotation.from_quat(q).as_matrix()), q
    # a round trip near 180 degrees keeps the rotation
    R = Rotation.from_rotvec(np.array([0.6, 0.0, 0.8]) * (np.pi - 1e-9)).as_matrix()
    assert rotation_error_deg(R_from_quat_xyzw(quat_xyzw_from_R(R)), R) < 1e-9


def test_quaternion_rejects_what_is_no_rotation():
    with pytest.raises(ValueError):
        quat_xyzw_from_R(np.diag([1.0, 1.0, -1.0]))  # a reflection
    with pytest.raises(ValueError):
        R_from_quat_xyzw(np.zeros(4))


def test_geometry_quaternions_do_not_import_scipy():
    code = (
        "import sys; import numpy as np; from occlusar.geometry import quat_xyzw_from_R, R_from_quat_xyzw; "
        "R_from_quat_xyzw(quat_xyzw_from_R(np.eye(3))); print('scipy' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
