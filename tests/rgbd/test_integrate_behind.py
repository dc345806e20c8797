"""Fusing each frame on its own thread while the next is tracked: the same run as fusing in line, errors kept."""

import numpy as np
import pytest

from occlusar.rgbd import fuse
from occlusar.rgbd.tsdf import TSDFVolume

from .test_watchdog import small_sequence


def _run(root, behind: bool):
    # every frame fused (the frames are 1 cm apart, at the default limits of leaving one out)
    cfg = fuse.FuseConfig(
        rgbd=root, integrate_behind=behind, voxel_size=0.02, integrate_min_rotation_deg=0, integrate_min_translation=0
    )
    times, poses, vol, stats = fuse.track_and_fuse(fuse.open_sequence(cfg), cfg)
    return poses, vol, stats


def test_fusing_behind_tracks_as_in_line_and_fuses_every_frame(scene, tmp_path):
    cams = small_sequence(scene, tmp_path / "rgbd")
    poses_b, vol_b, stats_b = _run(tmp_path / "rgbd", True)
    poses_l, vol_l, _ = _run(tmp_path / "rgbd", False)
    assert stats_b["tracked"] == 6 and vol_b.frames == vol_l.frames == 6  # the last frame fused too
    # the map a frame is tracked against lacks only the frame before it: as close to the truth as in line
    truth = [np.linalg.inv(cams[0]) @ c for c in cams]  # world = the first camera
    err_b = max(np.abs(p[:3, 3] - t[:3, 3]).max() for p, t in zip(poses_b, truth))
    err_l = max(np.abs(p[:3, 3] - t[:3, 3]).max() for p, t in zip(poses_l, truth))
    assert err_b < 5e-3 and err_l < 5e-3  # measured 2.4 and 3.0 mm (2 cm voxels)
    assert np.array_equal(_run(tmp_path / "rgbd", True)[0][-1], poses_b[-1])  # deterministic


def test_an_error_while_fusing_behind_reaches_the_caller(scene, tmp_path, monkeypatch):
    small_sequence(scene, tmp_path / "rgbd")
    real, calls = TSDFVolume.integrate, []

    def integrate(self, *a):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("fusion failed")
        return real(self, *a)

    monkeypatch.setattr(TSDFVolume, "integrate", integrate)
    with pytest.raises(RuntimeError, match="fusion failed"):
        _run(tmp_path / "rgbd", True)
