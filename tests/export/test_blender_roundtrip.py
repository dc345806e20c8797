"""The exported scene through real Blender: its Workbench renders match occlusar's renders of the same frames.

Blender renders one sample per pixel centre; occlusar's renderer (`view.offscreen.Renderer`, the
compositor's) renders at 4x the size, each pixel visible where at least half of its 4 x 4 sub-pixels'
coverage is (the composite's "coverage >= 1/2", without the 4x multisample's quantisation). Frame 4 has
no pose: Blender holds frame 3's camera and hides the virtual object, as composite passes it through.
The scene is built by `export --blender scene.py --save-blend scene.blend` (Blender runs the script) and
rendered from the saved .blend. Skipped when `blender` is not installed (`make setup-blender`); CI sets OCCLUSAR_REQUIRE_BLENDER=1 so the
skip becomes a failure there.
"""

import json
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from occlusar.export.cameras import gl_world_from_cam
from occlusar.geometry import invert
from occlusar.render.virtual import load_virtual
from occlusar.view.offscreen import Renderer
from tests.export.conftest import LOST, H, K, W, export, placed_virtual
from tests.export.silhouettes import compare

FRAMES = (1, LOST + 1, 6, 8)
SS = 4
HERE = Path(__file__).parent


@pytest.fixture(scope="module")
def saved_blend(blender, tracked_scene, tmp_path_factory):
    """The scene exported with --blender and --save-blend: the .blend that Blender built from the script."""
    out = tmp_path_factory.mktemp("blend")
    assert export(tracked_scene, "--blender", out / "scene.py", "--save-blend", out / "scene.blend") == 0
    return out / "scene.blend"


@pytest.fixture(scope="module")
def blender_renders(blender, saved_blend, tmp_path_factory):
    """Silhouettes rendered by Blender from the saved .blend (what an artist opens)."""
    out = tmp_path_factory.mktemp("blender_renders")
    cmd = [
        blender,
        "--background",
        str(saved_blend),
        "--python-exit-code",
        "1",
        "--python",
        str(HERE / "blender_silhouettes.py"),
        "--",
        str(out),
        *map(str, FRAMES),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return out


def occlusar_silhouettes(tracked_scene, cam_from_world) -> dict:
    """{"mesh", "virtual"}: (H, W) bool silhouettes from occlusar's renderer, coverage >= 1/2 at 4x4 sub-pixels."""
    K_ss = np.diag([SS, SS, 1.0]) @ K  # COLMAP's pixel convention scales exactly
    obj = load_virtual(tracked_scene["virt"])
    out = {}
    with Renderer(W * SS, H * SS) as r:
        r.add_mesh("mesh", tracked_scene["mesh"])
        r.add_mesh("virtual", obj.scene, pose=placed_virtual(tracked_scene))
        for name in ("mesh", "virtual"):
            a = r.render_rgba(K_ss, cam_from_world, W * SS, H * SS, only=[name], lambert=None)[0][..., 3]
            out[name] = a.reshape(H, SS, W, SS).mean(axis=(1, 3)) >= 127.5
    return out


def test_blender_renders_match_occlusars(tracked_scene, blender_renders, capsys):
    cfw = tracked_scene["cfw"]
    cams = json.loads((blender_renders / "cameras.json").read_text())["frames"]
    rows = []
    for f in FRAMES:
        i = f - 1
        held = i if i != LOST else LOST - 1  # no pose: Blender holds the last tracked pose
        assert np.abs(np.array(cams[str(f)]) - gl_world_from_cam(invert(cfw[held]))).max() < 1e-5
        ours = occlusar_silhouettes(tracked_scene, cfw[held])
        if i == LOST:
            ours["virtual"][:] = False  # composite draws nothing on a frame without a pose
        for name in ("mesh", "virtual"):
            png = cv2.imread(str(blender_renders / f"{name}_{f:04d}.png"), cv2.IMREAD_UNCHANGED)
            assert png is not None and png.shape[:2] == (H, W)
            theirs = png[..., 3] >= 128
            c = compare(theirs, ours[name])
            rows.append((f, name, c))
            assert c["iou"] >= 0.99, (f, name, c)
            assert c["edge_p99_px"] <= 1.0 and c["edge_max_px"] <= 1.5, (f, name, c)
            if name == "virtual" and i != LOST:
                assert c["area_px"] > 2000  # the object is in view: the comparison means something
    with capsys.disabled():
        print("\nBlender round trip (Workbench, one sample per pixel) vs occlusar's renderer (4x4 supersampled):")
        for f, name, c in rows:
            print(
                f"  frame {f} {name:8s} IoU {c['iou']:.4f}  edge offset mean {c['edge_mean_px']:.3f} px, "
                f"p99 {c['edge_p99_px']:.2f}, max {c['edge_max_px']:.2f}  ({c['area_px']} px)"
            )


def test_blenders_nuke_importer_reads_the_chan_file_as_the_camera(blender, tracked_scene, exported, tmp_path):
    """Blender's own .chan importer (order ZXY, Nuke's y up made z up) gives back the exported camera."""
    out = tmp_path / "chan.json"
    cmd = [
        blender,
        "--background",
        "--factory-startup",
        "--python-exit-code",
        "1",
        "--python",
        str(HERE / "blender_chan_import.py"),
        "--",
        str(exported["chan"]),
        str(out),
        "36",
        str(36.0 * H / W),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    got = json.loads(out.read_text())
    assert sorted(map(int, got)) == [i + 1 for i in range(len(tracked_scene["cfw"])) if i != LOST]
    for f, v in got.items():
        T = gl_world_from_cam(invert(tracked_scene["cfw"][int(f) - 1]))
        assert np.abs(np.array(v["matrix_world"]) - T).max() < 1e-5
        # the vertical field of view on a sensor of the image's aspect: Blender's fx is the camera's fy
        assert np.isclose(v["lens"] / 36.0 * W, K[1, 1], rtol=1e-5)


def test_the_plate_shows_the_videos_frame_on_every_checked_frame(tracked_scene, blender_renders):
    """Frame f of the Blender scene shows video frame f - 1 (frame 1 = the first frame)."""
    from occlusar.video_io import open_frames

    video = [rgb.astype(float) for _, _, rgb in open_frames(tracked_scene["video"]).frames()]
    for f in FRAMES:
        plate = cv2.imread(str(blender_renders / f"plate_{f:04d}.png"), cv2.IMREAD_COLOR)[..., ::-1].astype(float)
        diffs = [np.abs(plate - v).mean() for v in video]
        assert int(np.argmin(diffs)) == f - 1 and diffs[f - 1] < 3.0, (f, np.round(diffs, 1))
