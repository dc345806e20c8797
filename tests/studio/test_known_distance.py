"""The known distance from photo pixels (reconstruct --known-distance) and from scene points (the studio's
clicks): resolved on the mesh once, applied through the alignment stage, metres within 0.5 % of the truth."""

import numpy as np
import pytest

from occlusar.errors import InputError
from occlusar.geometry import project
from occlusar.pipeline.known_distance import (
    apply_known_distance,
    from_scene_points,
    read_known_distance,
    resolve_known_distance,
    scene_to_sfm,
)
from occlusar.sfm.align import read_scene_frame
from occlusar.workspace import Workspace

from .conftest import UNITS


def _pixel_of(ws, name, point_units):
    """The COLMAP pixel of a scene point in a reconstructed photo (working copies are the photo files here)."""
    from occlusar.composite.placement import photo_view

    view = photo_view(ws, name, "test")
    uv = project(view.camera.K_colmap, view.cam_from_world, np.asarray(point_units)[None])[0][0]
    return f"{name}:{uv[0]:.4f},{uv[1]:.4f}"


def test_photo_pixels_and_a_distance_give_metres(workspace_copy):
    root, mesh = workspace_copy
    ws = Workspace(root)
    a_true, b_true = np.array([-0.8, -0.4, 0.0]), np.array([0.9, 0.5, 0.0])  # two floor points, metres
    a, b = (_pixel_of(ws, "photo_001.jpg", p * UNITS) for p in (a_true, b_true))
    metres = float(np.linalg.norm(a_true - b_true))
    kd = resolve_known_distance(ws, a, b, metres)
    res = apply_known_distance(ws, kd)
    frame = read_scene_frame(ws)
    assert abs(frame.scale * UNITS - 1.0) < 0.005 and res["dense"] == []
    assert read_known_distance(ws) == kd
    again = resolve_known_distance(ws, a, b, metres)  # the recorded points, not found again on the new frame
    assert again == kd


def test_scene_points_go_to_the_sfm_frame_through_the_similarity(workspace_copy):
    root, _ = workspace_copy
    ws = Workspace(root)
    kd = from_scene_points(ws, [0.0, 0.0, 0.0], [0.37, 0.0, 0.0], 1.0)
    apply_known_distance(ws, kd)  # the frame is now scaled by 1 / 0.37
    T = read_scene_frame(ws).scene_from_sfm
    p = scene_to_sfm(ws, [[1.0, 2.0, 3.0]])[0]
    np.testing.assert_allclose(T[:3, :3] @ p + T[:3, 3], [1.0, 2.0, 3.0], atol=1e-12)


@pytest.mark.parametrize("metres, message", [(0.0, "positive number"), (float("nan"), "positive number")])
def test_bad_distances_are_one_line(workspace_copy, metres, message):
    root, _ = workspace_copy
    with pytest.raises(InputError, match=message):
        resolve_known_distance(Workspace(root), "photo_001.jpg:10,10", "photo_001.jpg:20,20", metres)


def test_a_pixel_off_the_photo_is_one_line(workspace_copy):
    root, _ = workspace_copy
    with pytest.raises(InputError, match="outside photo"):
        resolve_known_distance(Workspace(root), "photo_001.jpg:9999,10", "photo_001.jpg:20,20", 1.0)
