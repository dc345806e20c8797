"""Keyframe anchors of a video workspace: which map image a frame is, and its observations in frame pixels."""

import numpy as np

from occlusar.track.keyframed import anchor_observations, keyframe_anchors
from occlusar.track.map import TrackingMap


def _map() -> TrackingMap:
    eye = np.eye(4)
    return TrackingMap(
        points_xyz=np.zeros((3, 3)),
        obs_point=np.array([0, 1, 2], np.int32),
        obs_image=np.array([0, 1, 1], np.int32),
        obs_xy=np.array([[1.0, 1.0], [10.5, 20.5], [0.5, 0.5]], np.float32),
        obs_desc=np.zeros((3, 128), np.uint8),
        image_names=np.array(["frame_000000.jpg", "frame_000012.jpg"]),
        image_cam_from_world=np.stack([eye, eye]),
        image_K=np.stack([np.eye(3)] * 2),
        image_size=np.array([[320, 240], [320, 240]]),
        camera_K=np.eye(3),
        camera_size=np.array([320, 240]),
    )


def test_anchors_are_the_registered_keyframes():
    rec = {
        "keyframes": [
            {"name": "frame_000000.jpg", "frame": 0},
            {"name": "frame_000005.jpg", "frame": 5},
            {"name": "frame_000012.jpg", "frame": 12},
        ]
    }
    assert keyframe_anchors(_map(), rec) == {0: 0, 12: 1}  # frame 5 did not register


def test_observations_scaled_to_the_frame_in_opencv_pixels():
    xy, pid = anchor_observations(_map(), 1, (640, 480))  # the working copy was half size
    assert pid.tolist() == [1, 2]
    # COLMAP pixels scale about the image corner, then the pixel centre moves from 0.5 to 0
    assert np.allclose(xy, [[20.5, 40.5], [0.5, 0.5]])
