"""Neighbour selection and depth range from SfM points."""

import cv2
import numpy as np

from occlusar.dense.views import DenseView, depth_range, scaled_view, select_neighbours, view_points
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


def test_scaled_view_projects_where_cv2_resize_puts_the_pixel():
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    view = DenseView("a.jpg", K, se3(np.eye(3), np.zeros(3)), 640, 480, 1.0)
    small = scaled_view(view, 0.75)
    assert (small.width, small.height, small.scale) == (480, 360, 0.75)
    assert scaled_view(view, 1.0) is view
    X = np.array([0.31, -0.17, 2.0])
    u, v = (K @ X / X[2])[:2]
    us, vs = (small.K_opencv @ X / X[2])[:2]
    img = np.zeros((480, 640), np.float32)
    img[int(round(v)) - 2 : int(round(v)) + 3, int(round(u)) - 2 : int(round(u)) + 3] = 1.0  # a blob centred on (u, v)
    cu, cv = int(round(u)), int(round(v))
    shrunk = cv2.resize(img, (480, 360), interpolation=cv2.INTER_AREA)
    yy, xx = np.mgrid[0:360, 0:480]
    centroid = np.array([(shrunk * xx).sum(), (shrunk * yy).sum()]) / shrunk.sum()
    # the blob's centre is pixel (cu, cv): where the scaled K puts it, less the projection's offset from it;
    # a half-pixel slip in the convention would be 0.125 px here (the rest is the blob's sampling)
    expected = np.array([us, vs]) - 0.75 * np.array([u - cu, v - cv])
    assert np.allclose(centroid, expected, atol=0.05)
