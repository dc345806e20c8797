"""Lens distortion: pinhole canvas renders warped into distorted frame pixels."""

import numpy as np
import trimesh

from occlusar.geometry import se3
from occlusar.render.composite import OcclusionRenderer, blend_patches
from occlusar.render.distortion import LensWarp, distort_pixels
from occlusar.render.virtual import VirtualObject

W, H = 160, 120
K = np.array([[120.0, 0, 80.0], [0, 120.0, 60.0], [0, 0, 1]])  # COLMAP pixel convention
DIST = np.array([-0.25, 0.05, 0.001, -0.002])  # strong barrel distortion


def test_map_round_trips_and_canvas_covers_the_frame():
    warp = LensWarp(K, DIST, W, H)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    back = distort_pixels(K, DIST, (warp.map + warp.offset).reshape(-1, 2)).reshape(H, W, 2)
    assert np.abs(back[..., 0] - u).max() < 0.02 and np.abs(back[..., 1] - v).max() < 0.02
    cw, ch = warp.canvas_size
    assert cw > W and ch > H  # barrel: the undistorted frame is larger than the frame
    assert warp.map.min() >= 0 and warp.map[..., 0].max() < cw and warp.map[..., 1].max() < ch


def test_object_near_the_corner_lands_where_the_lens_puts_it():
    import cv2

    warp = LensWarp(K, DIST, W, H)
    box = trimesh.creation.box((0.12, 0.12, 0.12), transform=se3(np.eye(3), [-1.1, -0.8, 1.0]))
    obj = VirtualObject("box", None, trimesh.Scene(box), np.eye(4))
    cfw = se3(np.eye(3), [0.0, 0.0, 1.0])  # camera at the origin of a frame 1 m behind the world origin
    occ = OcclusionRenderer(warp.canvas_K, *warp.canvas_size, [obj], None)
    try:
        patches = [warp.warp(p) for p in occ.render_occluded(cfw)]
    finally:
        occ.close()
    _, mask = blend_patches(np.zeros((H, W, 3), np.uint8), [p for p in patches if p is not None])
    ys, xs = np.nonzero(mask)
    assert len(xs) > 30
    Kc = K.copy()
    Kc[:2, 2] -= 0.5
    corners = np.asarray(box.vertices)
    proj, _ = cv2.projectPoints(corners + [0, 0, 1.0], np.zeros(3), np.zeros(3), Kc, DIST)
    lo = proj.reshape(-1, 2).min(0)
    # the mask spans the distorted projection of the box (front face corners are its extremes here)
    assert abs(xs.min() - lo[0]) < 1.5 and abs(ys.min() - lo[1]) < 1.5
    # and is far from where a pinhole camera would draw it (the corner is pulled inwards)
    pin = (corners[:, :2] / (corners[:, 2:] + 1.0)) * 120.0 + [79.5, 59.5]
    assert xs.min() - pin[:, 0].min() > 3
