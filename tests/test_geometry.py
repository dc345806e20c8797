import numpy as np
from scipy.spatial.transform import Rotation

from occlusar.geometry import (
    apply_similarity_to_cam_from_world,
    camera_center,
    invert,
    project,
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
