"""`occlusar composite` end to end on a small rendered scene with known poses (no SfM in the loop)."""

import json

import cv2
import numpy as np
import pytest

from occlusar.cli import main
from occlusar.geometry import cam_from_world_looking_at, invert
from occlusar.metrics import pooled_iou
from occlusar.poses_io import write_tum
from occlusar.video_io import VideoWriter, open_frames
from occlusar.view.offscreen import Renderer

W, H, N = 192, 128, 6
K = np.array([[160.0, 0, 96.0], [0, 160.0, 64.0], [0, 0, 1]])


@pytest.fixture(scope="module")
def scene(tmp_path_factory, box, floor_and_pillar):
    """A floor and a pillar (the real scene), a video orbiting them, truth masks for a virtual box."""
    d = tmp_path_factory.mktemp("scene")
    real = floor_and_pillar.copy()
    virt = box([-0.3, -0.3, 0], [0.3, 0.3, 0.5], [60, 90, 220, 255])
    virt.export(d / "virt.obj")
    ws = d / "ws"
    (ws / "mesh").mkdir(parents=True)
    real.export(ws / "mesh" / "scene.ply")
    cfws = [
        cam_from_world_looking_at([2.2 * np.sin(a), -2.2 * np.cos(a), 1.0], [0, 0, 0.3])
        for a in np.linspace(-0.5, 0.5, N)
    ]
    r = Renderer(W, H)
    r.add_mesh("real", real)
    r.add_mesh("virt", virt)
    truth = []
    S = 4  # truth from 4x supersampled depth: visible where most of the pixel's area is visible
    K4 = np.diag([S, S, 1.0]) @ K  # COLMAP pixel convention scales exactly
    with VideoWriter(d / "video.mp4", 10.0, W, H) as vw:
        for cfw in cfws:
            vw.write(r.render(K, cfw, W, H, only=["real"])[0])
            real_d = r.render_depth(K4, cfw, S * W, S * H, only=["real"])
            virt_d = r.render_depth(K4, cfw, S * W, S * H, only=["virt"])
            vis = (virt_d > 0) & ((real_d == 0) | (virt_d < real_d))
            truth.append(vis.reshape(H, S, W, S).mean(axis=(1, 3)) > 0.5)
    r.close()
    wfc = [invert(c) for c in cfws]
    wfc[2] = None  # tracking lost on frame 2
    write_tum(d / "poses.txt", np.arange(N) / 10.0, wfc)
    (d / "intr.json").write_text(json.dumps({"video": {"K": K.tolist(), "width": W, "height": H}}))
    truth[2][:] = False
    return d, ws, truth


def composite(d, ws, *extra):
    args = [
        "composite",
        str(d / "video.mp4"),
        "--virtual",
        str(d / "virt.obj"),
        "-w",
        str(ws),
        "--poses-in",
        str(d / "poses.txt"),
        "--intrinsics",
        str(d / "intr.json"),
        *extra,
    ]
    with pytest.raises(SystemExit) as e:
        main(args)
        raise SystemExit(0)
    return e.value.code


def read_masks(folder):
    return [cv2.imread(str(folder / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED) for i in range(N)]


def test_composite_video_masks_poses_compare(scene, tmp_path, capsys):
    d, ws, truth = scene
    out = tmp_path / "out.mp4"
    code = composite(
        d,
        ws,
        "-o",
        str(out),
        "--masks",
        str(tmp_path / "m"),
        "--poses",
        str(tmp_path / "p.txt"),
        "--compare",
        str(tmp_path / "cmp.mp4"),
        "--force",
    )
    assert code == 0, capsys.readouterr().err
    src = open_frames(out)
    assert (src.width, src.height, src.count) == (W, H, N) and abs(src.fps - 10.0) < 1e-6
    assert open_frames(tmp_path / "cmp.mp4").width == 2 * W
    masks = read_masks(tmp_path / "m")
    assert all(m.shape == (H, W) and m.dtype == np.uint8 for m in masks)
    assert set(np.unique(np.concatenate([m.ravel() for m in masks]))) <= {0, 255}
    iou = pooled_iou(masks, truth)
    assert iou > 0.95, iou
    k = np.ones((3, 3), np.uint8)
    for m, t in zip(masks, truth):  # every disagreement is within a pixel of the true edge
        t8 = t.astype(np.uint8)
        edge = cv2.dilate(t8, k).astype(bool) & ~cv2.erode(t8, k).astype(bool)
        assert not np.any(((m > 0) != t) & ~edge)
    # the pillar really hides part of the box: drawing without occlusion is clearly worse
    code = composite(d, ws, "-o", str(tmp_path / "plain.mp4"), "--masks", str(tmp_path / "m0"), "--no-occlusion")
    assert code == 0
    assert pooled_iou(read_masks(tmp_path / "m0"), truth) < iou - 0.05
    # the lost frame passes through unchanged (up to the codec) and is reported
    assert masks[2].max() == 0
    assert "without pose" in capsys.readouterr().out
    camera, *lines = (tmp_path / "p.txt").read_text().splitlines()  # the camera drawn with, then a pose a frame
    assert camera.startswith("# camera ") and json.loads(camera[len("# camera ") :])["K"] == K.tolist()
    assert len(lines) == N and "nan" in lines[2] and "nan" not in lines[1]


def test_bad_inputs_are_one_line_errors(scene, tmp_path, capsys):
    d, ws, _ = scene
    assert composite(d, ws, "--virtual", str(tmp_path / "missing.obj"), "-o", str(tmp_path / "o.mp4")) != 0
    assert "missing.obj" in capsys.readouterr().err
    empty_ws = tmp_path / "empty_ws"
    assert composite(d, empty_ws, "-o", str(tmp_path / "o.mp4")) != 0
    err = capsys.readouterr().err
    assert "no scene mesh" in err and err.count("\n") == 1
    assert not empty_ws.exists()  # a failed run leaves no empty workspace behind
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert composite(d, ws, "-o", str(blocker / "o.mp4")) != 0
    assert "cannot write" in capsys.readouterr().err
    assert not (tmp_path / "o.mp4").exists()
    # the no-occlusion baseline needs no scene mesh
    assert composite(d, empty_ws, "-o", str(tmp_path / "o.mp4"), "--no-occlusion") == 0
    assert (tmp_path / "o.mp4").exists()


def test_object_outside_every_frame_warns(scene, tmp_path, capsys):
    d, ws, _ = scene
    code = composite(d, ws, "-o", str(tmp_path / "o.mp4"), "--position", "0,-40,0", "--force")
    assert code == 0
    captured = capsys.readouterr()
    assert "outside every frame" in captured.err + captured.out


def test_frame_folder_in_frame_folder_out(scene, tmp_path, capsys):
    d, ws, truth = scene
    frames = tmp_path / "frames"
    frames.mkdir()
    for i, _, rgb in open_frames(d / "video.mp4").frames():
        cv2.imwrite(str(frames / f"{i:06d}.png"), rgb[..., ::-1])
    args = [
        "composite",
        str(frames),
        "--virtual",
        str(d / "virt.obj"),
        "-w",
        str(ws),
        "--fps",
        "10",
        "--poses-in",
        str(d / "poses.txt"),
        "--intrinsics",
        str(d / "intr.json"),
        "-o",
        str(tmp_path / "out"),
        "--masks",
        str(tmp_path / "m"),
    ]
    with pytest.raises(SystemExit) as e:
        main(args)
        raise SystemExit(0)
    assert e.value.code == 0, capsys.readouterr().err
    out = sorted((tmp_path / "out").iterdir())
    assert [p.name for p in out] == [f"{i:06d}.png" for i in range(N)]
    assert cv2.imread(str(out[0])).shape == (H, W, 3)
    # lost frame 2 passes through exactly (PNG in, PNG out)
    assert np.array_equal(cv2.imread(str(out[2])), cv2.imread(str(frames / "000002.png")))
    assert pooled_iou(read_masks(tmp_path / "m"), truth) > 0.95


def test_rgbd_folder_dispatches_to_the_rgbd_compositor(scene, tmp_path, monkeypatch, capsys):
    import occlusar.composite.rgbd as rc
    from occlusar.video_io import is_rgbd_folder

    d, ws, _ = scene
    tum = tmp_path / "tum"
    (tum / "rgb").mkdir(parents=True)
    (tum / "depth.txt").write_text("# none\n")
    redwood = tmp_path / "redwood"
    (redwood / "color").mkdir(parents=True)
    (redwood / "depth").mkdir()
    assert is_rgbd_folder(tum) and is_rgbd_folder(redwood) and not is_rgbd_folder(d) and not is_rgbd_folder(tum / "rgb")
    seen = {}

    def fake(cfg, **kw):  # records what the dispatcher hands over (the RGB-D path has its own tests)
        from occlusar.composite.config import CompositeResult
        from occlusar.composite.inputs import load_objects, resolve_target

        seen.update(cfg=cfg, virtual=load_objects(cfg, resolve_target(cfg).placements))
        return CompositeResult(cfg.output, None, None, None, {"frames": 0, "lost_frames": 0, "fps": 0, "wall_s": 0})

    monkeypatch.setattr(rc, "run_rgbd_composite", fake)
    with pytest.raises(SystemExit) as e:
        main(
            [
                "composite",
                str(tum),
                "--virtual",
                str(d / "virt.obj"),
                "-w",
                str(ws),
                "-o",
                str(tmp_path / "o.mp4"),
                "--position",
                "1,2,3",
                "--depth-bias",
                "0.02",
            ]
        )
        raise SystemExit(0)
    assert e.value.code == 0, capsys.readouterr().err
    (obj,) = seen["virtual"]
    assert np.allclose(obj.world_from_object[:3, 3], [1, 2, 3]) and seen["cfg"].depth_bias_rel == 0.02


def test_the_run_is_recorded_and_no_pose_at_all_is_a_recorded_failure(scene, tmp_path, capsys):
    from occlusar.workspace import Workspace

    d, ws, _ = scene
    assert composite(d, ws, "-o", str(tmp_path / "o.mp4"), "--force") == 0
    rec = Workspace(ws).stage("composite")
    assert rec.status == "done" and rec.stats["frames_with_pose"] == N - 1 and rec.outputs["output"].endswith("o.mp4")
    capsys.readouterr()
    write_tum(tmp_path / "lost.txt", np.arange(N) / 10.0, [None] * N)
    args = [
        "composite",
        str(d / "video.mp4"),
        "--virtual",
        str(d / "virt.obj"),
        "-w",
        str(ws),
        "--intrinsics",
        str(d / "intr.json"),
        "--poses-in",
        str(tmp_path / "lost.txt"),
        "-o",
        str(tmp_path / "lost.mp4"),
    ]
    with pytest.raises(SystemExit) as e:
        main(args)
    assert e.value.code == 3
    err = capsys.readouterr().err
    assert err.startswith(f"error: 0/{N} frames have a pose") and err.count("\n") == 1
    assert not (tmp_path / "lost.mp4").exists() and not list(tmp_path.glob(".tmp-*"))
    rec = Workspace(ws).stage("composite")
    assert rec.status == "failed" and "StageFailed" in rec.error
