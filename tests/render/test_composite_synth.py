"""End to end on the project's synthetic scene: true mesh + true poses -> masks against the truth masks."""

import glob

import cv2
import pytest

from occlusar.cli import main
from occlusar.metrics import boundary_iou, pooled_iou
from occlusar.synth.generate import SynthConfig, generate_scene


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    cfg = SynthConfig(
        n_photos=2, n_frames=24, video_width=320, video_height=240, rgbd=False, video_frames=False, texture_px=256
    )
    generate_scene(root, cfg)
    return root


def _masks(folder):
    return [cv2.imread(f, cv2.IMREAD_UNCHANGED) for f in sorted(glob.glob(str(folder / "*.png")))]


def _composite(root, ws, masks, *extra):
    args = [
        "composite",
        str(root / "video.mp4"),
        "-w",
        str(ws),
        "-o",
        str(masks.parent / f"{masks.name}.mp4"),
        "--virtual",
        str(root / "virtual" / "object_behind.obj"),
        "--virtual",
        str(root / "virtual" / "object_front.obj"),
        "--mesh",
        str(root / "truth" / "scene.ply"),
        "--intrinsics",
        str(root / "truth" / "intrinsics.json"),
        "--poses-in",
        str(root / "truth" / "video_world_from_cam.txt"),
        "--masks",
        str(masks),
        *extra,
    ]
    with pytest.raises(SystemExit) as e:
        main(args)
        raise SystemExit(0)
    assert e.value.code == 0


def test_masks_match_truth_and_beat_no_occlusion(synth, tmp_path):
    truth = _masks(synth / "truth" / "masks")
    _composite(synth, tmp_path / "ws", tmp_path / "occ")
    _composite(synth, tmp_path / "ws", tmp_path / "plain", "--no-occlusion")
    occ, plain = _masks(tmp_path / "occ"), _masks(tmp_path / "plain")
    assert len(occ) == len(truth) == 24
    iou, iou_plain = pooled_iou(occ, truth), pooled_iou(plain, truth)
    # truth masks are exact (ray-cast at pixel centres); ours come from 4x multisample coverage >= 1/2,
    # so edge pixels whose centre is within ~1/8 px of the edge can go either way
    assert iou > 0.975, iou
    assert iou_plain < 0.9 and iou - iou_plain > 0.1, (iou, iou_plain)  # the scene really occludes
    assert boundary_iou(occ, truth, 3) > 0.9
