"""`occlusar composite` as the design writes it (no -w, no -o) and `--at` placement, on a small rendered scene."""

import json

import cv2
import numpy as np
import pytest

from occlusar.composite.placement import PlacementRequest, resolve_placements
from occlusar.geometry import cam_from_world_looking_at, invert, project
from occlusar.poses_io import write_tum
from occlusar.render.placement import AtPixel
from occlusar.render.virtual import Placement
from occlusar.sfm.model import CameraModel, ImageModel, SparseModel
from occlusar.video_io import VideoWriter, open_frames
from occlusar.view.offscreen import Renderer
from occlusar.workspace import Workspace
from tests.cli_runner import run_cli

W, H, N = 192, 128, 3
K = np.array([[160.0, 0, 96.0], [0, 160.0, 64.0], [0, 0, 1]])
PHOTO = "photo_000.png"
SPOT = np.array([0.4, 0.3, 0.0])  # a floor point the photo sees, where the object is to stand
BLUE = [60, 90, 220, 255]


@pytest.fixture(scope="module")
def scene(tmp_path_factory, box, floor_and_pillar):
    """./occlusar_ws/room: floor + pillar mesh, one reconstructed photo; a video with its poses beside it."""
    from occlusar.sfm.colmap_adapter import write_model

    d = tmp_path_factory.mktemp("placement")
    real = floor_and_pillar.copy()
    # a y-up OBJ (as exported by Blender), 30 cm wide, 50 cm tall, origin at the centre of its base
    box([-0.15, 0.0, -0.15], [0.15, 0.5, 0.15], BLUE).export(d / "stove.obj")
    ws = Workspace(d / "occlusar_ws" / "room")
    ws.mesh_dir.mkdir(parents=True, exist_ok=True)
    real.export(ws.scene_ply)
    cfw_photo = cam_from_world_looking_at([1.6, -1.8, 1.3], [0.2, 0.2, 0.2])
    r = Renderer(W, H)
    r.add_mesh("real", real)
    ws.images_dir.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(ws.images_dir / PHOTO), r.render(K, cfw_photo, W, H, only=["real"])[0][..., ::-1])
    cam = CameraModel(1, "PINHOLE", W, H, np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]]))
    write_model(
        SparseModel(
            {1: cam},
            {1: ImageModel(1, PHOTO, 1, cfw_photo)},
            np.zeros(0, np.int64),
            np.zeros((0, 3)),
            np.zeros((0, 3), np.uint8),
            np.zeros(0),
        ),
        ws.sparse_dir,
    )
    (ws.root / "manifest.json").write_text(json.dumps({"version": 1, "stages": {}}))
    cfws = [
        cam_from_world_looking_at([2.2 * np.sin(a), -2.2 * np.cos(a), 1.0], [0, 0, 0.3])
        for a in np.linspace(-0.3, 0.3, N)
    ]
    with VideoWriter(d / "video.mp4", 10.0, W, H) as vw:
        for cfw in cfws:
            vw.write(r.render(K, cfw, W, H, only=["real"])[0])
    r.close()
    write_tum(d / "poses.txt", np.arange(N) / 10.0, [invert(c) for c in cfws])
    (d / "intr.json").write_text(json.dumps({"K": K.tolist(), "width": W, "height": H}))
    uv = project(K, cfw_photo, SPOT[None])[0][0]
    return d, ws, cfw_photo, uv


def test_at_pixel_stands_the_object_on_the_floor(scene):
    d, ws, _, uv = scene
    req = PlacementRequest(at=AtPixel(PHOTO, tuple(uv)))
    (pl,) = resolve_placements(ws, [d / "stove.obj"], [Placement()], [req])
    T = pl.world_from_object()
    np.testing.assert_allclose(T @ [0, 0, 0, 1], [*SPOT, 1], atol=1e-6)  # origin on the floor point
    np.testing.assert_allclose(T @ [0, 0.5, 0, 1], [*(SPOT + [0, 0, 0.5]), 1], atol=1e-6)  # y up -> z up
    # --yaw and --position compose: 90 degrees about up, 2 cm higher
    req = PlacementRequest(at=AtPixel(PHOTO, tuple(uv)), yaw_deg=90.0)
    (pl,) = resolve_placements(ws, [d / "stove.obj"], [Placement(position=(0, 0, 0.02))], [req])
    np.testing.assert_allclose(pl.world_from_object() @ [0.1, 0, 0, 1], [*(SPOT + [0, 0.1, 0.02]), 1], atol=1e-6)


def test_no_w_no_o_uses_the_one_workspace_and_writes_beside_the_video(scene, monkeypatch, capsys):
    d, ws, _, uv = scene
    monkeypatch.chdir(d)
    out = d / "video_occlusar.mp4"
    args = [
        "composite",
        "video.mp4",
        "--virtual",
        "stove.obj",
        "--poses-in",
        "poses.txt",
        "--intrinsics",
        "intr.json",
        "--at",
        f"{PHOTO}:{uv[0]},{uv[1]}",
    ]
    assert run_cli(*args) == 0, capsys.readouterr().err
    assert str(out) in capsys.readouterr().out  # the path is printed
    assert open_frames(out).count == N
    # an existing file that this command did not write is never replaced without --overwrite
    (d / "clip.mp4").write_bytes((d / "video.mp4").read_bytes())
    theirs = d / "clip_occlusar.mp4"
    theirs.write_bytes((d / "video.mp4").read_bytes())
    before = theirs.read_bytes()
    args[1] = "clip.mp4"
    assert run_cli(*args) != 0
    err = capsys.readouterr().err
    assert "clip_occlusar.mp4" in err and "--overwrite" in err and err.count("\n") == 1, err
    assert theirs.read_bytes() == before
    assert run_cli(*args, "--overwrite") == 0
    assert theirs.read_bytes() != before and open_frames(theirs).count == N


def test_no_w_with_none_or_several_workspaces_asks_for_one(scene, tmp_path, monkeypatch, capsys):
    d, *_ = scene
    monkeypatch.chdir(tmp_path)
    args = ["composite", str(d / "video.mp4"), "--virtual", str(d / "stove.obj"), "--poses-in", str(d / "poses.txt")]
    assert run_cli(*args) != 0
    err = capsys.readouterr().err
    assert "no workspace under" in err and "-w" in err and err.count("\n") == 1
    for name in ("kitchen", "garden"):
        (tmp_path / "occlusar_ws" / name).mkdir(parents=True)
        (tmp_path / "occlusar_ws" / name / "manifest.json").write_text("{}")
    (tmp_path / "occlusar_ws" / "not_a_workspace").mkdir()
    assert run_cli(*args) != 0
    err = capsys.readouterr().err
    assert "2 workspaces" in err and "garden, kitchen" in err and "-w" in err and err.count("\n") == 1


@pytest.mark.parametrize(
    "at,expect",
    [
        ("photo_099.png:50,60", "photo_099.png is not in the reconstruction"),
        (f"{PHOTO}:500,60", "outside photo"),
        (f"{PHOTO}:96,2", "hits no surface"),
    ],
)
def test_at_bad_inputs_are_one_line_naming_photo_and_pixel(scene, tmp_path, capsys, at, expect):
    d, ws, _, _ = scene
    code = run_cli(
        "composite",
        str(d / "video.mp4"),
        "--virtual",
        str(d / "stove.obj"),
        "-w",
        str(ws.root),
        "--poses-in",
        str(d / "poses.txt"),
        "--at",
        at,
        "--preview",
        str(tmp_path / "p.png"),
    )
    err = capsys.readouterr().err
    assert code == 2 and expect in err and err.count("\n") == 1, err
    assert at.split(":")[0] in err and at.split(":")[1] in err  # names the photo and the pixel
    assert not (tmp_path / "p.png").exists()


def test_preview_over_the_at_photo_shows_the_object_standing_there(scene, tmp_path, capsys):
    d, ws, cfw_photo, uv = scene
    png = tmp_path / "preview.png"
    code = run_cli(
        "composite",
        str(d / "video.mp4"),
        "--virtual",
        str(d / "stove.obj"),
        "-w",
        str(ws.root),
        "--at",
        f"{PHOTO}:{uv[0]},{uv[1]}",
        "--preview",
        str(png),
    )
    assert code == 0, capsys.readouterr().err
    img = cv2.imread(str(png))[..., ::-1]
    assert img.shape == (H, W, 3)
    c, r = project(K, cfw_photo, (SPOT + [0, 0, 0.25])[None])[0][0]  # the middle of the standing object
    px = img[int(r), int(c)].astype(int)
    assert px[2] > px[0] + 60 and px[2] > px[1] + 40, px  # blue: the object is drawn there
    c, r = project(K, cfw_photo, (SPOT + [0, 0, 0.7])[None])[0][0]  # above it: the photo as it was
    assert img[int(r), int(c)][2] < img[int(r), int(c)][1] + 40


def test_preview_without_an_at_photo_is_the_first_video_frame(scene, tmp_path, capsys):
    d, ws, _, _ = scene
    png = tmp_path / "first.png"
    code = run_cli(
        "composite",
        str(d / "video.mp4"),
        "--virtual",
        str(d / "stove.obj"),
        "-w",
        str(ws.root),
        "--poses-in",
        str(d / "poses.txt"),
        "--intrinsics",
        str(d / "intr.json"),
        "--at",
        "-0.6,0.3,0",
        "--preview",
        str(png),
    )  # in view of frame 0, clear of the pillar
    assert code == 0, capsys.readouterr().err
    assert "frame 0" in capsys.readouterr().out
    first = next(iter(open_frames(d / "video.mp4").frames()))[2]
    img = cv2.imread(str(png))[..., ::-1].astype(int)
    changed = np.abs(img - first).sum(2) > 60
    assert 20 < changed.sum() < 0.5 * W * H  # the object drawn over the frame, the rest as it was
