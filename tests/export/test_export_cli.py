"""`occlusar export` on bad input and taken outputs: one line, non-zero exit, nothing written."""

import numpy as np

from occlusar.poses_io import read_tum, write_tum
from tests.export.conftest import export, run_cli


def one_line_error(capsys, *phrases) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("error: "), err
    for p in phrases:
        assert p in err[0], err[0]
    return err[0]


def test_nothing_to_export_and_save_blend_without_script(tracked_scene, tmp_path, capsys):
    assert export(tracked_scene) == 2
    one_line_error(capsys, "nothing to export")
    assert export(tracked_scene, "--save-blend", tmp_path / "s.blend") == 2
    one_line_error(capsys, "--save-blend needs --blender")
    assert not any(tmp_path.iterdir())


def test_existing_output_needs_overwrite(tracked_scene, tmp_path, capsys):
    chan = tmp_path / "cam.chan"
    chan.write_text("mine\n")
    assert export(tracked_scene, "--chan", chan, "--gltf", tmp_path / "s.glb") == 2
    one_line_error(capsys, "exists", "--overwrite")
    assert chan.read_text() == "mine\n" and not (tmp_path / "s.glb").exists()
    assert export(tracked_scene, "--chan", chan, "--overwrite") == 0
    assert len(chan.read_text().splitlines()) == 7


def test_an_input_is_never_an_output(tracked_scene, capsys):
    assert export(tracked_scene, "--chan", tracked_scene["poses"], "--overwrite") == 2
    one_line_error(capsys, "is an input")


def test_fewer_poses_than_frames_and_no_pose_at_all(tracked_scene, tmp_path, capsys):
    times, wfc = read_tum(tracked_scene["poses"])
    short = tmp_path / "short.txt"
    write_tum(short, times[:5], list(wfc[:5]))
    args = [
        "export",
        "-w",
        tracked_scene["ws"],
        "--video",
        tracked_scene["video"],
        "--intrinsics",
        tracked_scene["intr"],
        "--chan",
        tmp_path / "c.chan",
    ]
    assert run_cli(*args, "--poses", short) == 2
    one_line_error(capsys, "5 poses", "8 frames")
    lost = tmp_path / "lost.txt"
    write_tum(lost, times, [None] * len(times))
    assert run_cli(*args, "--poses", lost) == 2
    one_line_error(capsys, "0/8 frames have a pose")
    assert not (tmp_path / "c.chan").exists()


def test_no_size_known_and_missing_workspace(tracked_scene, tmp_path, capsys):
    args = ["--poses", tracked_scene["poses"], "--chan", tmp_path / "c.chan"]
    assert run_cli("export", "-w", tracked_scene["ws"], "--intrinsics", "430,446,251.3,170.6", *args) == 2
    one_line_error(capsys, "no image size")
    assert run_cli("export", "-w", tmp_path / "nope", *args) == 2
    one_line_error(capsys, "does not exist")


def test_export_is_recorded_in_the_workspace(tracked_scene, tmp_path):
    from occlusar.workspace import Workspace

    assert export(tracked_scene, "--chan", tmp_path / "c.chan") == 0
    rec = Workspace(tracked_scene["ws"]).stage("export")
    assert rec.status == "done" and rec.stats["frames_with_pose"] == 7
    assert np.allclose(rec.stats["intrinsics_colmap"], [430.0, 446.0, 251.3, 170.6])


def test_a_camera_alone_needs_no_scene_mesh(tracked_scene, tmp_path, capsys):
    ws = tmp_path / "ws"
    ws.mkdir()
    args = ["export", "-w", ws, "--poses", tracked_scene["poses"], "--intrinsics", tracked_scene["intr"]]
    assert run_cli(*args, "--chan", tmp_path / "c.chan", "--transforms", tmp_path / "t.json") == 0
    assert len((tmp_path / "c.chan").read_text().splitlines()) == 7
    capsys.readouterr()
    assert run_cli(*args, "--gltf", tmp_path / "s.glb") == 2
    one_line_error(capsys, "no scene mesh")
