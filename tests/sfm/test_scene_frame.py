"""Upright scene frame estimators on synthetic arrays (sfm/scene_frame.py)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occlusar.geometry import cam_from_world_looking_at
from occlusar.sfm.scene_frame import estimate_scene_frame, up_from_cameras


def _room(rng, n_floor=3000, n_wall=2000, n_box=1500):
    """Points of a floor (z = 0), a back wall (y = 1.5) and a box, truth frame (metres, z up)."""
    floor = np.c_[rng.uniform(-3, 3, n_floor), rng.uniform(-2, 1.5, n_floor), rng.normal(0, 0.002, n_floor)]
    wall = np.c_[rng.uniform(-3, 3, n_wall), 1.5 + rng.normal(0, 0.002, n_wall), rng.uniform(0, 2.5, n_wall)]
    box = np.c_[rng.uniform(-0.5, 0.5, n_box), rng.uniform(0, 0.5, n_box), rng.uniform(0.05, 0.8, n_box)]
    return np.r_[floor, wall, box], slice(0, n_floor), slice(n_floor, n_floor + n_wall)


def _arc_cameras(rng, n=24, roll_deg=0.0, arc=130.0):
    cams = []
    for a in np.radians(np.linspace(-arc / 2, arc / 2, n)):
        c = np.array([3 * np.sin(a), -3 * np.cos(a), rng.choice([0.9, 1.7])])
        T = cam_from_world_looking_at(c, [0, 0.25, 0.3] + rng.normal(0, 0.05, 3))
        roll = Rotation.from_rotvec([0, 0, np.radians(rng.normal(0, roll_deg))]).as_matrix() if roll_deg else np.eye(3)
        T[:3, :3] = roll @ T[:3, :3]
        T[:3, 3] = roll @ T[:3, 3]
        cams.append(T)
    return np.array(cams)


def _to_sfm(points, cams, s, R, t):
    """Points and cam_from_world moved into an arbitrary SfM frame X_sfm = s R X + t."""
    pts = s * points @ R.T + t
    out = cams.copy()
    for i, T in enumerate(cams):
        out[i, :3, :3] = T[:3, :3] @ R.T
        out[i, :3, 3] = s * T[:3, 3] - T[:3, :3] @ R.T @ t
    return pts, out


def test_frame_recovers_floor_wall_and_scale_in_an_arbitrary_sfm_frame():
    rng = np.random.default_rng(1)
    points, floor, wall = _room(rng)
    R, s, t = Rotation.random(random_state=3).as_matrix(), 0.37, np.array([1.0, 2.0, 3.0])
    pts, cams = _to_sfm(points, _arc_cameras(rng), s, R, t)
    frame = estimate_scene_frame(pts, cams, scale=1 / s)
    X = pts @ frame.scene_from_sfm[:3, :3].T + frame.scene_from_sfm[:3, 3]
    assert abs(np.median(X[floor, 2])) < 1e-3  # floor at z = 0, metres
    assert np.median(X[wall, 1]) > 0.5  # the wall is along +y, away from the cameras
    assert np.std(X[wall, 1]) < 0.005  # ... and x runs along it
    A = frame.scene_from_sfm[:3, :3] * s @ R  # scene_from_truth rotation (about z only)
    assert np.degrees(np.arccos(np.clip(A[2, 2], -1, 1))) < 0.05
    assert abs(np.linalg.det(frame.scene_from_sfm[:3, :3]) ** (1 / 3) * s - 1) < 1e-9
    assert frame.stats["floor_source"] == "plane" and frame.stats["wall_source"] == "wall plane"
    assert frame.stats["up_source"] == "photos + floor plane + wall plane"
    assert frame.stats["wall_tilt_before_deg"] < 0.05  # the wall, left out, agrees with photos + floor
    assert frame.stats["floor_inliers"] >= 3000


def test_up_from_cameras_reports_roll_spread_and_drops_sideways_photos():
    rng = np.random.default_rng(2)
    cams = _arc_cameras(rng, roll_deg=2.0)
    est = up_from_cameras(cams)
    assert np.degrees(np.arccos(est.up[2])) < 1.5  # 2 deg of random roll over 24 photos
    assert 1.0 < est.spread_deg < 3.5
    sideways = cams.copy()
    r90 = Rotation.from_rotvec([0, 0, np.pi / 2]).as_matrix()
    sideways[5, :3, :3] = r90 @ sideways[5, :3, :3]
    est2 = up_from_cameras(sideways)
    assert est2.outliers == (5,)
    assert np.degrees(np.arccos(est2.up[2])) < 1.5


def test_photos_facing_one_way_are_degenerate_and_a_wall_fixes_up():
    cams = []
    for x in np.linspace(-2, 2, 8):  # all looking at the wall, pitched up by 15 degrees
        c = np.array([x, -3.0, 1.5])
        cams.append(cam_from_world_looking_at(c, c + [0, 1.0, np.tan(np.radians(15))]))
    cams = np.array(cams)
    est = up_from_cameras(cams)
    assert est.degenerate
    assert 10 < np.degrees(np.arccos(est.up[2])) < 20  # leans with the photos' pitch
    fixed = up_from_cameras(cams, wall_normal=np.array([0, 1.0, 0]))
    assert np.degrees(np.arccos(fixed.up[2])) < 0.01


def test_no_floor_falls_back_to_lowest_points_and_marker_fixes_floor():
    rng = np.random.default_rng(4)
    points, floor, wall = _room(rng)
    walls_only = points[wall]
    cams = _arc_cameras(rng)
    frame = estimate_scene_frame(walls_only, cams)
    assert frame.floor is None and frame.stats["floor_source"] == "lowest points"
    marked = estimate_scene_frame(points, cams, floor_point=np.array([0.3, -0.8, 0.05]))
    assert marked.stats["floor_source"] == "marker"
    X = points @ marked.scene_from_sfm[:3, :3].T + marked.scene_from_sfm[:3, 3]
    assert np.median(X[floor, 2]) == pytest.approx(-0.05, abs=2e-3)


def test_sloping_ground_gives_way_to_the_wall_and_photos():
    rng = np.random.default_rng(5)
    points, floor, wall = _room(rng)
    slope = Rotation.from_rotvec([np.radians(3.0), 0, 0]).as_matrix()  # ground tilted 3 deg towards the wall
    points[floor] = points[floor] @ slope.T
    cams = _arc_cameras(rng, roll_deg=1.0)
    frame = estimate_scene_frame(points, cams)
    assert frame.stats["up_source"] == "photos + wall plane"
    assert frame.stats["floor_slope_deg"] == pytest.approx(3.0, abs=0.3)
    assert abs(90 - np.degrees(np.arccos(abs(frame.up @ [0, 1.0, 0])))) < 0.1  # the wall is vertical


def test_a_marker_on_a_table_does_not_move_the_floor():
    rng = np.random.default_rng(6)
    points, floor, wall = _room(rng)
    cams = _arc_cameras(rng)
    frame = estimate_scene_frame(points, cams, floor_point=np.array([0.0, 0.2, 0.8]))  # on the box's top
    assert frame.stats["floor_source"] == "plane"
    assert frame.stats["marker_above_floor_plane_units"] == pytest.approx(0.8, abs=0.01)
    X = points @ frame.scene_from_sfm[:3, :3].T + frame.scene_from_sfm[:3, 3]
    assert abs(np.median(X[floor, 2])) < 1e-3
