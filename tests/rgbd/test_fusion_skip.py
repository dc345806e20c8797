"""Frames that barely moved since the last frame fused are tracked but left out of the volume."""

import numpy as np

from occlusar.rgbd import fuse

from .test_watchdog import small_sequence


def _run(root, **kw):
    cfg = fuse.FuseConfig(rgbd=root, voxel_size=0.02, **kw)
    times, poses, vol, stats = fuse.track_and_fuse(fuse.open_sequence(cfg), cfg)
    return poses, vol, stats


def test_a_frame_within_the_limits_of_the_last_fused_is_tracked_not_fused(scene, tmp_path):
    cams = small_sequence(scene, tmp_path / "rgbd")  # six frames 1 cm apart, turning by about 0.2 deg each
    truth = [np.linalg.inv(cams[0]) @ c for c in cams]
    # 2.5 cm: frames 1 and 2 stay within it of frame 0, frame 3 is past it; then 4 and 5 within it of 3
    poses, vol, stats = _run(
        tmp_path / "rgbd", integrate_min_rotation_deg=5.0, integrate_min_translation=0.025, integrate_max_skip=3
    )
    assert stats["tracked"] == 6 and stats["unfused"] == 4 and vol.frames == 2
    assert max(np.abs(p[:3, 3] - t[:3, 3]).max() for p, t in zip(poses, truth)) < 1e-2  # 2 cm voxels: 6.0 mm
    # at most integrate_max_skip in a row: 1 fuses every other frame (0, 2, 4)
    _, vol, stats = _run(
        tmp_path / "rgbd", integrate_min_rotation_deg=5.0, integrate_min_translation=0.025, integrate_max_skip=1
    )
    assert stats["unfused"] == 3 and vol.frames == 3
    # a turn past its limit fuses the frame however little it moved
    _, vol, stats = _run(
        tmp_path / "rgbd", integrate_min_rotation_deg=0.05, integrate_min_translation=0.025, integrate_max_skip=3
    )
    assert stats["unfused"] == 0 and vol.frames == 6


def test_limits_of_zero_fuse_every_frame(scene, tmp_path):
    small_sequence(scene, tmp_path / "rgbd")
    _, vol, stats = _run(tmp_path / "rgbd", integrate_min_rotation_deg=0.0, integrate_min_translation=0.0)
    assert stats["unfused"] == 0 and vol.frames == 6


def test_the_finest_icp_step_is_at_most_the_frame_to_map_ratio(scene, tmp_path):
    small_sequence(scene, tmp_path / "rgbd")  # 160x120: the model map is the frame's own size
    seq = fuse.open_sequence(fuse.FuseConfig(rgbd=tmp_path / "rgbd"))
    tracker = fuse.Tracker(seq, fuse.FuseConfig(rgbd=tmp_path / "rgbd"))
    assert (tracker.wm, tracker.hm) == (160, 120) and tracker.cfg.icp.fine_step == 1
    assert fuse.FuseConfig(rgbd=tmp_path).icp.fine_step == 3  # at 640x480 (a 256x192 map) the default holds


def test_a_map_is_tracked_against_again_while_the_pose_stays_within_the_limits_of_its_own(scene, tmp_path, monkeypatch):
    cams = small_sequence(scene, tmp_path / "rgbd")  # six frames 1 cm apart, turning by about 0.2 deg each
    truth = [np.linalg.inv(cams[0]) @ c for c in cams]
    calls = []
    raycast = fuse.TSDFVolume.raycast_depth

    def counted(self, *a, **kw):
        calls.append(1)
        return raycast(self, *a, **kw)

    monkeypatch.setattr(fuse.TSDFVolume, "raycast_depth", counted)
    # 1.5 cm, once: frame 2 reuses frame 1's map (raycast at frame 0, 1 cm away), frame 3 raycasts (at most
    # one reuse), frame 4 reuses that, frame 5 raycasts: 3 maps for 5 tracked frames
    poses, _, stats = _run(tmp_path / "rgbd", model_reuse_rotation_deg=1.0, model_reuse_translation=0.015)
    assert stats["tracked"] == 6 and stats["reused_maps"] == 2 and len(calls) == 3
    assert max(np.abs(p[:3, 3] - t[:3, 3]).max() for p, t in zip(poses, truth)) < 1e-2
    # 2.5 cm, up to 3 in a row: frames 2 and 3 track against frame 1's map (pose 2 is 2 cm from pose 0),
    # frame 4 raycasts at pose 3 (3 cm from 0), frame 5 reuses that
    calls.clear()
    _, _, stats = _run(
        tmp_path / "rgbd", model_reuse_rotation_deg=1.0, model_reuse_translation=0.025, model_reuse_max=3
    )
    assert stats["reused_maps"] == 3 and len(calls) == 2
    # a turn past its limit raycasts however little the camera moved; limits of 0 raycast every frame
    for rot, move in ((0.05, 0.025), (0.0, 0.0)):
        calls.clear()
        _, _, stats = _run(tmp_path / "rgbd", model_reuse_rotation_deg=rot, model_reuse_translation=move)
        assert stats["reused_maps"] == 0 and len(calls) == 5
