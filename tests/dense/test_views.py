"""Neighbour selection and depth range from SfM points."""

import numpy as np

from occlusar.dense.views import depth_range, select_neighbours, view_points
from occlusar.geometry import se3
from occlusar.sfm.model import CameraModel, ImageModel, SparseModel


def _model():
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-1, 1, (300, 2)), rng.uniform(4, 6, 300)]
    cam = CameraModel(1, "PINHOLE", 640, 480, np.array([500.0, 500, 320, 240]))
    images = {}
    for i, x in enumerate([0.0, 0.02, 0.7, 5.0, 0.0]):  # ref, tiny baseline, good, too wide, forward motion
        z = 1.0 if i == 4 else 0.0
        images[i + 1] = ImageModel(
            i + 1, f"im{i}.jpg", 1, se3(np.eye(3), np.array([-x, 0, -z])), np.zeros((300, 2)), np.arange(300)
        )
    return SparseModel({1: cam}, images, np.arange(300), pts, np.zeros((300, 3), np.uint8), np.zeros(300))


def test_neighbours_prefer_a_moderate_angle_and_skip_forward_motion():
    m = _model()
    nb = select_neighbours(m, "im0.jpg", 4, 2.0, 30.0)
    assert nb[0] == "im2.jpg"  # ~8 deg at 5 m
    assert "im3.jpg" not in nb  # ~45 deg: beyond max angle
    assert "im4.jpg" not in nb  # baseline along the optical axis


def test_depth_range_covers_the_points_seen():
    m = _model()
    near, far = depth_range(m, "im0.jpg", view_points(m))
    assert near < 4.0 and far > 6.0 and near > 2.0 and far < 9.0
