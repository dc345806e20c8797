"""The RGB-D composite (occlusar.composite.rgbd, rgbd.occlusion): exact image geometry of the virtual layer, and every
composite option honoured or refused with one line."""

import cv2
import numpy as np
import pytest
import trimesh

from occlusar.poses_io import write_tum
from occlusar.workspace import Workspace
from tests.cli_runner import run_cli

W, H, N = 64, 48, 3
FX, FY, CX, CY = 60.0, 60.0, 31.3, 23.7  # OpenCV's pixel convention (TUM): top-left pixel centre at (0, 0)
Z, HX, HY = 2.0, 0.4, 0.3  # a quad facing the camera at depth Z, half-sizes HX x HY


@pytest.fixture(scope="module")
def rgbd(tmp_path_factory):
    """A TUM folder (grey frames, a flat wall 3.9 m away), a fused workspace (no mesh) and a quad OBJ."""
    root = tmp_path_factory.mktemp("rgbd")
    far = np.full((H, W), 19500, np.uint16)  # a wall 3.9 m away, behind the quad (depth scale 5000 / m)
    near = np.full((H, W), 7500, np.uint16)  # a wall 1.5 m away, in front of it
    holes = np.zeros((H, W), np.uint16)  # no reading but one pixel (far)
    holes[0, 0] = 19500
    for name, depth in (("seq", far), ("near", near), ("holes", holes)):
        _tum_folder(root / name, depth)
    ws = Workspace(root / "ws")
    write_tum(ws.trajectory_path, np.arange(N) / 30, [np.eye(4)] * N)
    with ws.run_stage(
        "fuse", {"layout": "tum", "intrinsics": [FX, FY, CX, CY], "depth_scale": 5000.0, "max_depth": 4.0}, {}
    ) as st:
        st.outputs = {"trajectory": ws.trajectory_path}
    quad = trimesh.Trimesh(
        [[-HX, -HY, Z], [HX, -HY, Z], [HX, HY, Z], [-HX, HY, Z]], [[0, 2, 1], [0, 3, 2]], process=False
    )
    quad.visual.face_colors = [255, 255, 255, 255]
    quad.export(root / "quad.obj")
    return root


def _tum_folder(seq, depth):
    (seq / "rgb").mkdir(parents=True)
    (seq / "depth").mkdir()
    for i in range(N):
        cv2.imwrite(str(seq / "rgb" / f"{i}.png"), np.full((H, W, 3), 40, np.uint8))
        cv2.imwrite(str(seq / "depth" / f"{i}.png"), depth)
    (seq / "rgb.txt").write_text("".join(f"{i / 30:.6f} rgb/{i}.png\n" for i in range(N)))
    (seq / "depth.txt").write_text("".join(f"{i / 30:.6f} depth/{i}.png\n" for i in range(N)))


def _args(root, out, *extra, seq="seq"):
    return ["composite", root / seq, "--virtual", root / "quad.obj", "-w", root / "ws", "-o", out, *extra]


def test_virtual_layer_sits_on_the_opencv_pixel_grid_of_the_sequence(rgbd, tmp_path):
    """The quad's mask is centred where the sequence's (OpenCV-convention) K projects it: a renderer
    fed that K unconverted (COLMAP's convention) would draw it half a pixel up and left."""
    assert run_cli(*_args(rgbd, tmp_path / "o.mp4", "--masks", tmp_path / "m")) == 0
    mask = cv2.imread(str(tmp_path / "m" / "000000.png"), cv2.IMREAD_UNCHANGED) > 0
    # OpenCV convention: pixel (x, y) is centred at (x, y). The quad projects onto cx +- fx*HX/Z,
    # cy +- fy*HY/Z, edges 0.3 px from the nearest pixel centres, so the mask is exactly the pixels
    # whose centres lie inside; a half-pixel shift moves every edge across a row or column of centres.
    x, y = np.arange(W), np.arange(H)
    inside_x = (x > CX - FX * HX / Z) & (x < CX + FX * HX / Z)
    inside_y = (y > CY - FY * HY / Z) & (y < CY + FY * HY / Z)
    expected = inside_y[:, None] & inside_x[None, :]
    assert expected.sum() == 24 * 18
    assert np.array_equal(mask, expected), (np.nonzero(mask.any(0))[0][[0, -1]], np.nonzero(mask.any(1))[0][[0, -1]])


def _masks(folder):
    return [cv2.imread(str(folder / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED) > 0 for i in range(N)]


QUAD_PX = 24 * 18


def test_occlusion_by_the_sensor_and_no_occlusion_and_compare(rgbd, tmp_path):
    assert (
        run_cli(
            *_args(rgbd, tmp_path / "o.mp4", "--masks", tmp_path / "m", "--compare", tmp_path / "c.mp4", seq="near")
        )
        == 0
    )
    assert all(m.sum() == 0 for m in _masks(tmp_path / "m"))  # the wall at 1.5 m hides the quad at 2 m
    assert run_cli(*_args(rgbd, tmp_path / "p.mp4", "--masks", tmp_path / "m0", "--no-occlusion", seq="near")) == 0
    assert all(m.sum() == QUAD_PX for m in _masks(tmp_path / "m0"))
    from occlusar.video_io import open_frames

    cmp = open_frames(tmp_path / "c.mp4")
    assert (cmp.width, cmp.height, cmp.count) == (2 * W, H, N)
    _, _, frame = next(iter(cmp.frames()))
    left, right = frame[:, :W].astype(int), frame[:, W:].astype(int)
    quad = _masks(tmp_path / "m0")[0]
    assert left[quad].mean() > 200 and abs(right[quad].mean() - 40) < 8  # without | with occlusion


def test_poses_in_replaces_the_trajectory(rgbd, tmp_path):
    shifted = np.eye(4)
    shifted[0, 3] = 0.5  # camera 0.5 m to the right: the quad moves fx * 0.5 / Z = 15 px left
    write_tum(tmp_path / "p.txt", np.arange(N) / 30, [shifted] * N)
    assert run_cli(*_args(rgbd, tmp_path / "o.mp4", "--masks", tmp_path / "m", "--poses-in", tmp_path / "p.txt")) == 0
    xs = np.nonzero(_masks(tmp_path / "m")[0].any(0))[0]
    assert (xs[0], xs[-1]) == (20 - 15, 43 - 15)


def test_a_mesh_fills_the_sensor_holes_and_is_decimated(rgbd, tmp_path):
    assert run_cli(*_args(rgbd, tmp_path / "o.mp4", "--masks", tmp_path / "m", seq="holes")) == 0
    assert all(m.sum() == QUAD_PX for m in _masks(tmp_path / "m"))  # holes, no fused mesh: nothing hides it
    wall = trimesh.creation.icosphere(subdivisions=4, radius=0.01)  # 5120 faces, flattened into a wall at 1.5 m
    wall.vertices = wall.vertices * [300, 300, 1] + [0, 0, 1.5]
    wall.export(tmp_path / "wall.ply")
    assert (
        run_cli(
            *_args(
                rgbd,
                tmp_path / "o2.mp4",
                "--masks",
                tmp_path / "m2",
                "--mesh",
                tmp_path / "wall.ply",
                "--occluder-faces",
                "500",
                seq="holes",
            )
        )
        == 0
    )
    assert all(m.sum() == 0 for m in _masks(tmp_path / "m2"))
    cached = Workspace(rgbd / "ws").occluder_path(tmp_path / "wall.ply", 500)
    assert 0 < len(trimesh.load(cached, process=False).faces) <= 500


def test_preset_and_fps_reach_the_video(rgbd, tmp_path):
    from occlusar.video_io import open_frames

    assert run_cli(*_args(rgbd, tmp_path / "fast.mp4", "--preset", "ultrafast", "--fps", "12")) == 0
    assert run_cli(*_args(rgbd, tmp_path / "default.mp4")) == 0
    assert (
        abs(open_frames(tmp_path / "fast.mp4").fps - 12) < 1e-6
        and abs(open_frames(tmp_path / "default.mp4").fps - 30) < 0.1
    )
    # libx264 writes its settings into the stream: ultrafast turns CABAC off, superfast keeps it
    assert b"cabac=0" in (tmp_path / "fast.mp4").read_bytes() and b"cabac=1" in (tmp_path / "default.mp4").read_bytes()


@pytest.mark.parametrize("flag", [["--intrinsics", "60,60,32,24"], ["--estimate-focal"]])
def test_options_it_cannot_honour_are_refused_with_one_line(rgbd, tmp_path, capsys, flag):
    assert run_cli(*_args(rgbd, tmp_path / "o.mp4", *flag)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and flag[0] in err and "Traceback" not in err
    assert not (tmp_path / "o.mp4").exists()


def test_no_pose_for_any_frame_is_a_stage_failure(rgbd, tmp_path, capsys):
    (tmp_path / "p.txt").write_text("".join(f"{i / 30 + 100:.6f} 0 0 0 0 0 0 1\n" for i in range(N)))  # other times
    assert run_cli(*_args(rgbd, tmp_path / "o.mp4", "--poses-in", tmp_path / "p.txt")) == 3
    errors = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "0/3 frames" in errors[0]
    assert not (tmp_path / "o.mp4").exists()
