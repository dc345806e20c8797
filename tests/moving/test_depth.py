"""The contact rule on a synthetic floor: a blob standing on it gets the depth of its vertical plane."""

import numpy as np

from occlusar.geometry import invert, world_from_cam_looking_at
from occlusar.moving.depth import IN_FRONT, NO_MOVER, blob_depths, column_groups, down_direction, pinhole_grid

W, H = 160, 120
K = np.array([[120.0, 0, W / 2], [0, 120.0, H / 2], [0, 0, 1]])
CFW = invert(world_from_cam_looking_at(np.array([0.0, -3.0, 1.2]), np.array([0.0, 0.0, 0.6])))


def _floor_depth():
    """z of the floor (world z = 0) at every pixel centre, 0 above the horizon."""
    uv = pinhole_grid(0, 0, W, H).reshape(-1, 2)
    rays = np.c_[uv, np.ones(len(uv))] @ np.linalg.inv(K).T
    R, t = CFW[:3, :3], CFW[:3, 3]
    C = -R.T @ t
    d_world = rays @ R  # rows: R^T r
    s = -C[2] / d_world[:, 2]
    return np.where(s > 0, s, 0).reshape(H, W).astype(np.float32)  # rays have z = 1 in the camera: s is z


def _project(X):
    Xc = CFW[:3, :3] @ X + CFW[:3, 3]
    return (K @ Xc)[:2] / Xc[2], Xc[2]


def test_down_is_down_for_an_upright_camera():
    d = down_direction(K, CFW, np.array([0, 0, 1.0]), np.array([W / 2, H / 2]))
    assert d[1] > 0.99


def test_a_blob_standing_on_the_floor_gets_its_contact_depth():
    floor = _floor_depth()
    foot, z_foot = _project(np.array([0.0, 0.0, 0.0]))  # a thing standing at the world origin
    head, _ = _project(np.array([0.0, 0.0, 1.0]))
    mask = np.zeros((H, W), bool)
    x0, x1 = int(foot[0]) - 8, int(foot[0]) + 8
    mask[int(head[1]) : int(foot[1]), x0:x1] = True
    depth = floor.copy()
    depth[mask] = 0.0  # the reconstruction knows no thing there: under the blob the plate shows the floor behind
    z, blobs = blob_depths(mask, np.where(mask, floor, depth), pinhole_grid(0, 0, W, H), K, CFW, [0, 0, 1])
    assert len(blobs) == 1 and blobs[0].contact is not None
    assert abs(blobs[0].contact[2]) < 0.05 and np.linalg.norm(blobs[0].contact[:2]) < 0.1
    # each pixel at the depth of the vertical plane through the contact facing the camera (here y = 0)
    ys, xs = np.nonzero(mask)
    rays = np.c_[xs + 0.5, ys + 0.5, np.ones(len(xs))] @ np.linalg.inv(K).T
    R, t = CFW[:3, :3], CFW[:3, 3]
    C = -R.T @ t
    expected = -C[1] / (rays @ R)[:, 1]  # ray C + z R^T r meets y = 0
    assert np.all(np.abs(z[mask] - expected) < 0.03 * expected)
    assert abs(np.median(z[mask]) - z_foot) < 0.1 * z_foot
    assert np.all(z[~mask] == NO_MOVER)


def test_a_blob_without_visible_contact_is_in_front():
    floor = _floor_depth()
    mask = np.zeros((H, W), bool)
    mask[60:, 40:70] = True  # its bottom leaves the image
    z, blobs = blob_depths(mask, floor, pinhole_grid(0, 0, W, H), K, CFW, [0, 0, 1])
    assert blobs[0].contact is None and np.all(z[mask] == IN_FRONT)


def test_a_blob_above_a_wall_is_in_front():
    mask = np.zeros((H, W), bool)
    mask[20:50, 40:70] = True
    wall = np.full((H, W), 3.0, np.float32)  # a fronto-parallel wall below it: no upward-facing contact
    z, blobs = blob_depths(mask, wall, pinhole_grid(0, 0, W, H), K, CFW, [0, 0, 1])
    assert blobs[0].contact is None and np.all(z[mask] == IN_FRONT)


def test_two_things_found_as_one_blob_get_their_own_contact():
    """A near thing cut by the frame's bottom touching, in the image, one that stands on the floor: one
    blob, no contact as a whole; its columns' runs are looked at again and the standing one is placed."""
    floor = _floor_depth()
    foot, _ = _project(np.array([0.0, 0.0, 0.0]))
    head, _ = _project(np.array([0.0, 0.0, 1.0]))
    mask = np.zeros((H, W), bool)
    x0, x1 = int(foot[0]) - 8, int(foot[0]) + 8
    mask[int(head[1]) : int(foot[1]), x0:x1] = True  # standing at the origin
    mask[int(head[1]) :, x0 - 20 : x0] = True  # beside it, reaching the bottom of the image
    standing = mask.copy()
    standing[:, :x0] = False
    plate = floor  # the reconstruction knows neither thing: the plate shows the floor under both
    z_old, blobs_old = blob_depths(mask, plate, pinhole_grid(0, 0, W, H), K, CFW, [0, 0, 1])
    assert len(blobs_old) == 1 and blobs_old[0].contact is None and np.all(z_old[mask] == IN_FRONT)
    z, blobs = blob_depths(mask, plate, pinhole_grid(0, 0, W, H), K, CFW, [0, 0, 1], split_jump=0.15)
    assert len(blobs) == 1 and blobs[0].contact is not None
    assert abs(blobs[0].contact[2]) < 0.05 and np.linalg.norm(blobs[0].contact[:2]) < 0.1
    # the standing part at its plane's depth (the camera is 3 m away), the one cut by the bottom in front
    assert np.all(np.abs(z[standing] - 3.0) < 0.3)
    assert np.all(z[mask & ~standing] == IN_FRONT)


def test_a_thing_standing_farther_back_beside_a_nearer_one_gets_its_own_contact():
    """A near thing standing on the floor touching, in the image, one that stands farther back: one blob,
    whose contact (its lowest pixels) is the near one's; the farther one's columns, whose bottom stands
    higher up the picture, are placed on their own contact, not on the near one's plane."""
    floor = _floor_depth()
    near_foot, _ = _project(np.array([0.0, -1.0, 0.0]))  # 2 m from the camera
    near_head, _ = _project(np.array([0.0, -1.0, 1.3]))
    far_foot, _ = _project(np.array([0.0, 0.0, 0.0]))  # 3 m
    mask = np.zeros((H, W), bool)
    x0 = int(near_foot[0])
    mask[max(int(near_head[1]), 0) : int(near_foot[1]), x0 - 25 : x0] = True  # the near one
    mask[max(int(near_head[1]), 0) : int(far_foot[1]), x0 : x0 + 20] = True  # the far one beside it
    far = mask.copy()
    far[:, :x0] = False
    z, blobs = blob_depths(mask, floor, pinhole_grid(0, 0, W, H), K, CFW, [0, 0, 1], split_jump=0.15)
    assert len(blobs) == 1 and blobs[0].contact is not None
    assert abs(blobs[0].contact[1] + 1.0) < 0.1  # the blob's contact: the near one's
    assert np.all(np.abs(z[mask & ~far] - 2.0) < 0.3)
    assert np.all(np.abs(z[far] - 3.0) < 0.3)
    # without the split (as before) the farther one stood on the nearer one's plane
    z_old, _ = blob_depths(mask, floor, pinhole_grid(0, 0, W, H), K, CFW, [0, 0, 1])
    assert np.all(np.abs(z_old[far] - 2.0) < 0.3)


def test_a_narrow_run_of_columns_beside_a_standing_thing_keeps_its_plane():
    """A step of one thing's outline (a slanted or rounded corner, a notch the comparison cut) is a run of
    a few columns whose bottom stands higher: below it the plate shows the floor behind the thing, a
    contact too far back. Runs narrower than a fifth of the blob keep the blob's plane."""
    floor = _floor_depth()
    near_foot, _ = _project(np.array([0.0, -1.0, 0.0]))
    near_head, _ = _project(np.array([0.0, -1.0, 1.3]))
    far_foot, _ = _project(np.array([0.0, 0.0, 0.0]))
    mask = np.zeros((H, W), bool)
    x0 = int(near_foot[0])
    mask[max(int(near_head[1]), 0) : int(near_foot[1]), x0 - 25 : x0] = True
    mask[max(int(near_head[1]), 0) : int(far_foot[1]), x0 : x0 + 4] = True  # 4 of 29 columns
    z, blobs = blob_depths(mask, floor, pinhole_grid(0, 0, W, H), K, CFW, [0, 0, 1], split_jump=0.15)
    assert blobs[0].contact is not None and np.all(np.abs(z[mask] - 2.0) < 0.3)
    z, _ = blob_depths(mask, floor, pinhole_grid(0, 0, W, H), K, CFW, [0, 0, 1], split_jump=0.15, split_min_share=0.1)
    assert np.all(np.abs(z[:, x0 : x0 + 4][mask[:, x0 : x0 + 4]] - 3.0) < 0.3)  # a wide enough run: its own


def test_column_groups_split_where_the_lowest_pixel_jumps():
    mask = np.zeros((40, 30), bool)
    mask[5:40, 0:10] = True  # lowest pixel 39
    mask[5:25, 10:20] = True  # lowest pixel 24: a jump of 15
    mask[5:27, 20:30] = True  # 26: a step of 2
    ys, xs = np.nonzero(mask)
    groups = column_groups(ys, xs, jump=5)
    assert [sorted(set(xs[g])) for g in groups] == [list(range(10)), list(range(10, 30))]
    assert sum(len(g) for g in groups) == len(ys)
    assert len(column_groups(ys, xs, jump=20)) == 1
