"""End to end on a small synthetic Kinect-noise sequence: `occlusar fuse`, rerun skip, RGB-D composite, bad input."""

import cv2
import numpy as np
import pytest

from occlusar.geometry import invert
from occlusar.metrics import ate_by_time
from occlusar.poses_io import read_tum
from tests.cli_runner import run_cli


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from occlusar.synth.generate import SynthConfig, generate_scene

    root = tmp_path_factory.mktemp("synth")
    generate_scene(
        root,
        SynthConfig(
            n_photos=0,
            n_frames=40,
            video_width=320,
            video_height=240,
            rgbd_noise=True,
            video_frames=False,
            texture_px=128,
        ),
    )
    return root


@pytest.mark.slow
def test_fuse_tracks_fuses_and_composites_a_noisy_synthetic_sequence(synth, tmp_path, capsys):
    ws = tmp_path / "ws"
    assert run_cli(*["fuse", str(synth / "rgbd"), "-w", str(ws)]) == 0
    out = capsys.readouterr().out
    assert "40 tracked of 40" in out
    te, Pe = read_tum(ws / "trajectory.txt")
    tg, Pg = read_tum(synth / "truth" / "video_world_from_cam.txt")
    assert len(te) == 40 and np.allclose(Pe[0], np.eye(4))  # world = first camera
    ate = ate_by_time(te, Pe, tg, Pg)
    assert ate["path_length_m"] > 1.0  # metres of camera path
    assert ate["rmse_m"] < 0.01, ate
    assert (ws / "mesh" / "scene.ply").stat().st_size > 10_000 and (ws / "mesh" / "scene.obj").exists()

    # rerun: skipped from the manifest
    assert run_cli(*["fuse", str(synth / "rgbd"), "-w", str(ws)]) == 0
    assert "up to date" in capsys.readouterr().out

    # depth-based composite: virtual objects (truth frame) placed in the fused frame via frame 0's true pose
    from occlusar.composite.config import CompositeConfig
    from occlusar.composite.rgbd import run_rgbd_composite
    from occlusar.metrics import pooled_iou
    from occlusar.render.virtual import Placement

    fused_from_truth = tuple(map(tuple, invert(Pg[0])))
    objs = sorted((synth / "virtual").glob("*.obj"))
    cfg = CompositeConfig(
        video=synth / "rgbd",
        virtual=objs,
        output=tmp_path / "out.mp4",
        placements=[Placement(matrix=fused_from_truth)] * len(objs),
        masks_dir=tmp_path / "masks",
        poses_out=tmp_path / "poses.txt",
        workspace=ws,
    )
    res = run_rgbd_composite(cfg)
    assert res.stats["frames"] == 40 and res.stats["lost_frames"] == 0
    assert (tmp_path / "out.mp4").stat().st_size > 0
    preds = [cv2.imread(str(tmp_path / "masks" / f"{i:06d}.png"), 0) > 0 for i in range(40)]
    trues = [cv2.imread(str(synth / "truth" / "masks" / f"{i:06d}.png"), 0) > 0 for i in range(40)]
    assert sum(t.sum() for t in trues) > 40 * 500  # the objects are really in view
    # 320x240 and 40 frames (fast motion): measured 0.84; at 640x480, 120 frames: 0.953 (benchmarks/rgbd_eval.py)
    assert pooled_iou(preds, trues) > 0.8


def test_fuse_bad_input_is_one_line(tmp_path, capsys):
    (tmp_path / "rgbd").mkdir()
    (tmp_path / "rgbd" / "rgb.txt").write_text("0.0 rgb/a.png\n")
    code = run_cli(*["fuse", str(tmp_path / "rgbd"), "-w", str(tmp_path / "ws")])
    err = capsys.readouterr().err
    assert code == 2
    assert "depth.txt is missing" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    code = run_cli(*["fuse", str(tmp_path / "rgbd"), "-w", str(tmp_path / "ws"), "--intrinsics", "1,2"])
    assert code == 2 and "fx,fy,cx,cy" in capsys.readouterr().err
