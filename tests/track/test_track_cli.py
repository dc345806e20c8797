"""`occlusar track` end to end on a generated scene (reconstruct -> track -> compare with the truth),
and its bad-input behaviour: one-line error, non-zero exit, no traceback, no poses file."""

import numpy as np
import pytest

from occlusar.geometry import rotation_error_deg
from occlusar.metrics import align_similarity, align_world_from_cam
from occlusar.poses_io import read_tum
from occlusar.workspace import Workspace
from tests.track.conftest import error_line, run_occlusar


@pytest.fixture(scope="module")
def reconstructed(tmp_path_factory):
    from occlusar.synth.generate import SynthConfig, generate_scene

    root = tmp_path_factory.mktemp("track_e2e")
    generate_scene(root / "scene", SynthConfig(n_photos=14, n_frames=30, texture_px=512, rgbd=False))
    rc, out, err = run_occlusar("reconstruct", root / "scene" / "photos", "-w", root / "ws", "--max-features", "2000")
    assert rc == 0, err
    return root


@pytest.mark.slow
def test_track_cli_poses_match_truth(reconstructed):
    from occlusar.sfm.colmap_adapter import read_model
    from occlusar.synth.generate import read_truth

    root = reconstructed
    truth = read_truth(root / "scene")
    K = truth.K_video
    intr = f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"  # the truth K is in COLMAP's convention, as --intrinsics
    rc, out, err = run_occlusar(
        "track",
        root / "scene" / "video.mp4",
        "-w",
        root / "ws",
        "--poses",
        root / "poses.txt",
        "--intrinsics",
        intr,
        "--states",
        root / "states.csv",
    )
    assert rc == 0, err
    assert "tracked" in out and "relocalised" in out and "TRACKED" in out
    from occlusar.track.states import read_states

    states = read_states(root / "states.csv")
    assert [r[0] for r in states] == list(range(30)) and {r[1] for r in states} <= {"TRACKED", "LIMITED"}
    assert all(r[2] >= 15 and r[3] < 2.0 for r in states)
    times, wfc = read_tum(root / "poses.txt")
    assert len(times) == 30 and np.allclose(np.diff(times), 1 / 30, atol=1e-3)
    model = read_model(Workspace(root / "ws").scene_model_dir)  # poses are in the frame the tracker read
    names = [im.name for im in model.images.values()]
    s, R, t = align_similarity(
        np.array([model.image_by_name(n).center for n in names]),
        np.array([truth.photos_world_from_cam[n][:3, 3] for n in names]),
    )
    ok = [i for i in range(30) if np.all(np.isfinite(wfc[i]))]
    assert len(ok) == 30  # at most 2 % without a pose: none of 30
    rot = [
        rotation_error_deg(align_world_from_cam(wfc[i], s, R, t)[:3, :3], truth.video_world_from_cam[i][:3, :3])
        for i in ok
    ]
    pos = [
        np.linalg.norm(align_world_from_cam(wfc[i], s, R, t)[:3, 3] - truth.video_world_from_cam[i][:3, 3]) for i in ok
    ]
    assert np.median(rot) < 0.3
    assert np.median(pos) < 0.01 * 2.4  # the video circles the scene at 2.4 m
    rec = Workspace(root / "ws").stage("tracking")
    assert rec.status == "done" and rec.stats["frames"] == 30 and rec.stats["lost"] == 0
    assert rec.stats["lifting"] and rec.stats["states"]["LOST"] == 0


@pytest.mark.slow
def test_video_of_another_scene_is_refused(reconstructed, tmp_path):
    from occlusar.synth.generate import SynthConfig, generate_scene

    generate_scene(tmp_path / "other", SynthConfig(seed=5, n_photos=0, n_frames=6, texture_px=512, rgbd=False))
    rc, _, err = run_occlusar(
        "track", tmp_path / "other" / "video_frames", "-w", reconstructed / "ws", "--poses", tmp_path / "p.txt"
    )
    assert rc == 3 and "no frame" in error_line(err) and "could be localised" in err
    assert not (tmp_path / "p.txt").exists()
    rec = Workspace(reconstructed / "ws").stage("tracking")
    assert rec.status == "failed" and "0/6 frames tracked" in rec.error


def test_bad_inputs(tmp_path):
    ws = tmp_path / "ws"
    ws.mkdir()
    frames = tmp_path / "frames"
    frames.mkdir()
    rc, _, err = run_occlusar("track", tmp_path / "missing.mp4", "-w", ws, "--poses", tmp_path / "p.txt")
    assert rc == 2 and "reconstruction" in error_line(err)  # the workspace is checked first: no model
    rc, _, err = run_occlusar("track", frames, "-w", tmp_path / "nows", "--poses", tmp_path / "p.txt")
    assert rc == 2 and "does not exist" in error_line(err)
    rc, _, err = run_occlusar("track", frames, "-w", ws, "--poses", tmp_path / "p.txt", "--intrinsics", "500,500,x,1")
    assert rc == 2 and "--intrinsics" in error_line(err)
    assert not (tmp_path / "p.txt").exists()


@pytest.mark.slow
def test_bad_videos_with_a_reconstruction(reconstructed, tmp_path):
    ws = reconstructed / "ws"
    rc, _, err = run_occlusar("track", tmp_path / "missing.mp4", "-w", ws, "--poses", tmp_path / "p.txt")
    assert rc == 2 and "does not exist" in error_line(err)
    (tmp_path / "empty").mkdir()
    rc, _, err = run_occlusar("track", tmp_path / "empty", "-w", ws, "--poses", tmp_path / "p.txt")
    assert rc == 2 and "no frames" in error_line(err)
    (tmp_path / "junk.mp4").write_bytes(b"\x00garbage" * 100)
    rc, _, err = run_occlusar("track", tmp_path / "junk.mp4", "-w", ws, "--poses", tmp_path / "p.txt")
    assert rc == 2 and "cannot read video" in error_line(err)
    import cv2

    mixed = tmp_path / "mixed"
    mixed.mkdir()
    first = cv2.imread(str(reconstructed / "scene" / "video_frames" / "000000.png"))
    cv2.imwrite(str(mixed / "000000.png"), first)
    cv2.imwrite(str(mixed / "000001.png"), cv2.resize(first, (320, 240)))
    rc, _, err = run_occlusar("track", mixed, "-w", ws, "--poses", tmp_path / "p.txt")
    assert rc == 2 and "all frames must have one size" in error_line(err)
    assert not (tmp_path / "p.txt").exists()
