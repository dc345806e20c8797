"""Pose smoothing: jitter goes down, a constant-velocity motion passes with no lag, a sudden change at once."""

import numpy as np
from scipy.spatial.transform import Rotation

from occlusar.geometry import camera_center, rotation_error_deg, se3
from occlusar.track.smoothing import PoseSmoother


def _path(n, deg_per_frame, m_per_frame):
    """cam_from_world of a camera turning about y and moving along x at constant speed (5 m from the scene)."""
    out = []
    for i in range(n):
        R = Rotation.from_euler("y", deg_per_frame * i, degrees=True).as_matrix()  # world_from_cam rotation
        c = np.array([m_per_frame * i, 0.0, -5.0])
        out.append(se3(R.T, -R.T @ c))
    return out


def _noisy(path, rng, deg, m):
    out = []
    for T in path:
        dR = Rotation.from_rotvec(np.radians(deg) * rng.normal(size=3)).as_matrix()
        R, c = T[:3, :3].T @ dR, camera_center(T) + m * rng.normal(size=3)
        out.append(se3(R.T, -R.T @ c))
    return out


def _errors(est, true):
    rot = [rotation_error_deg(a[:3, :3], b[:3, :3]) for a, b in zip(est, true)]
    pos = [np.linalg.norm(camera_center(a) - camera_center(b)) for a, b in zip(est, true)]
    return np.array(rot), np.array(pos)


def test_jitter_is_reduced():
    rng = np.random.default_rng(0)
    true = _path(200, 0.2, 0.004)
    meas = _noisy(true, rng, 0.012, 0.0015)  # at the configured jitter (0.02 deg, 0.0005 x 5 m)
    sm = PoseSmoother()
    out = [sm(T, 5.0) for T in meas]
    r_raw, p_raw = _errors(meas[20:], true[20:])
    r_s, p_s = _errors(out[20:], true[20:])
    assert np.median(r_s) < 0.75 * np.median(r_raw)
    assert np.median(p_s) < 0.75 * np.median(p_raw)


def test_constant_fast_motion_has_no_lag():
    true = _path(40, 4.0, 0.08)  # 120 deg/s and 2.4 m/s at 30 fps
    sm = PoseSmoother()
    out = [sm(T, 5.0) for T in true]
    rot, pos = _errors(out[3:], true[3:])
    assert rot.max() < 0.01 and pos.max() < 1e-4


def test_sudden_stop_is_followed_at_once():
    moving, still = _path(20, 3.0, 0.05), _path(20, 3.0, 0.05)[-1]
    true = moving + [still] * 20
    sm = PoseSmoother()
    out = [sm(T, 5.0) for T in true]
    rot, pos = _errors(out, true)
    assert rot[20:].max() < 3.0 * 0.6 and rot[25:].max() < 0.05  # overshoot under 0.6 frame, settled soon
    assert pos[25:].max() < 0.005
