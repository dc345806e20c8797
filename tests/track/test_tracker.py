"""Tracker on exact synthetic geometry: rendered photos with depth make the map, a rendered video is tracked."""

import numpy as np
import pytest

from occlusar.camera import COLMAP, Camera, parse_intrinsics
from occlusar.errors import InputError
from occlusar.geometry import camera_center, rotation_error_deg
from occlusar.track import Tracker, TrackingMap, frame_camera


@pytest.fixture(scope="module")
def tmap(synth_map):
    return synth_map


def _errors(poses, truth):
    rot, pos = [], []
    for fp, T in zip(poses, truth):
        if fp.cam_from_world is not None:
            rot.append(rotation_error_deg(fp.cam_from_world[:3, :3], T[:3, :3]))
            pos.append(np.linalg.norm(camera_center(fp.cam_from_world) - camera_center(T)))
    return np.array(rot), np.array(pos)


def test_tracks_smooth_video_accurately(synth, tmap):
    tr = Tracker(tmap, synth.camera)
    poses = [tr.process(f) for f in synth.frames]
    rot, pos = _errors(poses, synth.video_cfw)
    statuses = [p.status for p in poses]
    assert statuses[0] == "relocalised"
    assert statuses.count("lost") <= 0.02 * len(poses)
    assert statuses.count("tracked") >= 0.9 * len(poses)  # KLT carries most frames, SIFT relocalises few
    assert np.median(rot) < 0.3 and rot.max() < 0.6
    assert np.median(pos) < 0.01 * synth.distance
    ok = [p for p in poses if p.cam_from_world is not None]
    assert all(p.n_inliers >= 15 and p.reproj_err < 2.0 and 0 < p.confidence <= 1 for p in ok)


def test_cut_in_video_relocalises_without_wrong_pose(synth, tmap):
    order = list(range(0, 15)) + list(range(45, 60))  # a jump of 30 frames (about 40 degrees round the scene)
    tr = Tracker(tmap, synth.camera)
    poses = [tr.process(synth.frames[i]) for i in order]
    rot, pos = _errors(poses, [synth.video_cfw[i] for i in order])
    assert rot.max() < 0.6 and pos.max() < 0.02 * synth.distance  # every pose reported is right
    assert poses[15].status in ("relocalised", "lost")
    assert sum(p.cam_from_world is not None for p in poses) >= len(order) - 2


def test_other_scene_gives_no_pose(synth, tmap, synth_factory):
    other = synth_factory(n_photos=0, n_frames=8, seed=7)  # same layout, other textures
    tr = Tracker(tmap, synth.camera)
    poses = [tr.process(f) for f in other.frames]
    assert all(p.status == "lost" and p.cam_from_world is None for p in poses)


def test_blank_frames_are_lost_then_tracking_resumes(synth, tmap):
    tr = Tracker(tmap, synth.camera)
    blank = np.zeros_like(synth.frames[0])
    seq = [synth.frames[0], synth.frames[1], blank, blank, synth.frames[4], synth.frames[5]]
    poses = [tr.process(f) for f in seq]
    assert [p.status for p in poses[2:4]] == ["lost", "lost"]
    assert poses[4].status == "relocalised" and poses[5].status == "tracked"
    rot, _ = _errors([poses[4], poses[5]], [synth.video_cfw[4], synth.video_cfw[5]])
    assert rot.max() < 0.3


def test_wrong_frame_size_is_refused(synth, tmap):
    tr = Tracker(tmap, synth.camera)
    with pytest.raises(ValueError):
        tr.process(np.zeros((10, 10, 3), np.uint8))


def test_map_roundtrip(tmp_path, tmap):
    tmap.save(tmp_path / "map.npz")
    back = TrackingMap.load(tmp_path / "map.npz")
    assert np.array_equal(back.obs_desc, tmap.obs_desc) and np.allclose(back.points_xyz, tmap.points_xyz)
    assert list(back.image_names) == list(tmap.image_names)


def test_frame_camera_scales_the_reconstruction_camera(tmap):
    cam = frame_camera(tmap, 320, 240)
    assert cam.size == (320, 240)
    np.testing.assert_allclose(cam.K_colmap, np.diag([0.5, 0.5, 1]) @ tmap.camera_K)
    given = frame_camera(tmap, 320, 240, parse_intrinsics("100,100,160,120", COLMAP))
    assert given.params() == (100, 100, 160, 120) and given.size == (320, 240)  # bare numbers: not scaled
    sized = frame_camera(tmap, 320, 240, Camera.from_params(200, 200, 320, 240, 640, 480))
    assert sized.params() == (100, 100, 160, 120)  # a camera of known size is scaled to the frames
    with pytest.raises(InputError, match="aspect"):
        frame_camera(tmap, 320, 180)


def test_focal_of_another_camera_is_estimated(synth, tmap):
    from occlusar.track.focal import estimate_focal
    from occlusar.view.offscreen import Renderer

    K_true = synth.K.copy()
    K_true[0, 0] = K_true[1, 1] = 470.0  # the video camera is wider than the photos' (520 px)
    with Renderer(synth.w, synth.h) as r:
        r.add_mesh("scene", synth.scene)
        frames = [r.render(K_true, synth.video_cfw[i], synth.w, synth.h, flat=True)[0] for i in (0, 10, 20, 30)]
    cam, info = estimate_focal(tmap, frames, synth.camera)
    assert info["frames_used"] == 4
    assert abs(cam.fx - 470.0) < 0.003 * 470.0 and cam.fx == cam.fy
    assert np.allclose(cam.K_colmap[:2, 2], synth.K[:2, 2])
    tr = Tracker(tmap, cam)
    fp = tr.process(frames[0])
    assert rotation_error_deg(fp.cam_from_world[:3, :3], synth.video_cfw[0][:3, :3]) < 0.2


def test_focal_of_a_distorting_lens_is_estimated_with_its_radial_term(synth, tmap):
    import cv2

    from occlusar.track.focal import estimate_focal
    from occlusar.view.offscreen import Renderer

    K_true = synth.K.copy()
    K_true[0, 0] = K_true[1, 1] = 470.0
    k1 = -0.12  # barrel, as a compact zoom's at its wide end
    # the distorted frame at pixel u shows the undistorted render at undistort(u)
    grid = np.stack(np.meshgrid(np.arange(synth.w), np.arange(synth.h)), -1).reshape(-1, 1, 2).astype(np.float64)
    und = cv2.undistortPoints(grid, K_true, np.array([k1, 0, 0, 0.0]), P=K_true).reshape(synth.h, synth.w, 2)
    with Renderer(synth.w, synth.h) as r:
        r.add_mesh("scene", synth.scene)
        frames = [r.render(K_true, synth.video_cfw[i], synth.w, synth.h, flat=True)[0] for i in (0, 10, 20, 30)]
    maps = und[..., 0].astype(np.float32), und[..., 1].astype(np.float32)
    frames = [cv2.remap(f, *maps, cv2.INTER_LINEAR) for f in frames]
    cam, info = estimate_focal(tmap, frames, synth.camera)
    assert info["frames_used"] == 4
    assert abs(cam.fx / 470.0 - 1) < 0.01 and abs(cam.dist[0] - k1) < 0.03, (cam.fx, cam.dist)
    plain, _ = estimate_focal(tmap, frames, synth.camera, fit_radial=False)
    assert abs(plain.fx / 470.0 - 1) > 2 * abs(cam.fx / 470.0 - 1), (plain.fx, cam.fx)
