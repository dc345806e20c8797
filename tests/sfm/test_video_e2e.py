"""End to end on the generator's video only: reconstruct VIDEO (SfM), then track the same video through the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.faults.conftest import run_cli


@pytest.mark.slow
def test_video_only_reconstruct_then_track(tmp_path):
    from occlusar.geometry import rotation_error_deg
    from occlusar.poses_io import read_tum
    from occlusar.synth import SynthConfig, generate_scene, read_truth
    from occlusar.synth.handheld import video_only_config

    scene = tmp_path / "scene"
    generate_scene(
        scene,
        video_only_config(
            SynthConfig(seed=1, n_frames=40, video_width=640, video_height=480, truth_depth=False, texture_px=512)
        ),
    )
    video, ws = scene / "video.mp4", tmp_path / "ws"
    run = run_cli("reconstruct", str(video), "-w", str(ws), "--until", "sfm")
    assert run.returncode == 0, run.stderr
    rec = json.loads((ws / "keyframes.json").read_text())
    blurred = set(json.loads((scene / "truth" / "video_blur.json").read_text())["blurred_frames"])
    keys = [k["frame"] for k in rec["keyframes"]]
    assert rec["rotation"] == 270 and (rec["width"], rec["height"]) == (480, 640) and rec["frames"] == 40
    assert len(keys) >= 6 and not blurred & set(keys) and blurred <= set(rec["blurred"])
    assert all(abs(k["time_s"] - k["frame"] / 30.0) < 1e-3 for k in rec["keyframes"])
    assert sorted(p.name for p in (ws / "keyframes").iterdir()) == [k["name"] for k in rec["keyframes"]]

    poses = tmp_path / "poses.txt"
    run = run_cli("track", str(video), "-w", str(ws), "--poses", str(poses))
    assert run.returncode == 0, run.stderr
    _, est = read_tum(poses)
    truth = read_truth(scene)
    assert len(est) == 40 and all(np.all(np.isfinite(T)) for T in est)  # every frame posed
    # orientations aligned (along a video path a similarity of the centres fixes the rotation loosely, and its
    # error enters every frame: 0.36 and 0.63 deg in two runs here). The generator's renders are not bit-reproducible,
    # so the figure varies run to run: median 0.14-0.35 deg over 6 runs at 320x240, 0.10-0.14 over 3 at this size
    true_R = [T[:3, :3] for T in truth.video_world_from_cam]
    U, _, Vt = np.linalg.svd(sum(t @ T[:3, :3].T for t, T in zip(true_R, est)))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    errs = [rotation_error_deg(R @ T[:3, :3], t) for T, t in zip(est, true_R)]
    assert np.median(errs) < 0.3 and max(errs) < 1.0

    # composite of the same video, its workspace found under ./occlusar_ws by the video: the same poses
    (tmp_path / "occlusar_ws").mkdir()
    ws.rename(tmp_path / "occlusar_ws" / "video")
    comp_poses = tmp_path / "comp_poses.txt"
    run = run_cli(
        "composite",
        str(video),
        "--virtual",
        str(scene / "virtual" / "object_front.obj"),
        "--no-occlusion",
        "-o",
        str(tmp_path / "out.mp4"),
        "--poses",
        str(comp_poses),
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr
    _, comp = read_tum(comp_poses)
    assert len(comp) == 40 and np.allclose(np.array(comp), np.array(est), atol=1e-6)
