"""A tiny composite scene without SfM: a floor mesh as the workspace's scene, three PNG frames, known poses
and intrinsics, a virtual box standing on the floor in view of every frame."""

import json

import numpy as np
import pytest
import trimesh

from occlusar.cli import main
from tests.gl_scene import write_posed_frames

W, H, N = 96, 64, 3
K = np.array([[80.0, 0.0, 48.0], [0.0, 80.0, 32.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    """dict: root, ws (mesh/scene.ply only), frames (folder of N PNGs), poses (TUM), intr (JSON), virt (OBJ)."""
    d = tmp_path_factory.mktemp("composite_scene")
    (d / "ws" / "mesh").mkdir(parents=True)
    trimesh.creation.box([4.0, 4.0, 0.1]).apply_translation([0, 0, -0.05]).export(d / "ws" / "mesh" / "scene.ply")
    virt = trimesh.creation.box([0.4, 0.4, 0.4]).apply_translation([0, 0, 0.2])
    virt.visual.face_colors = [220, 40, 40, 255]
    virt.export(d / "virt.obj")
    write_posed_frames(d, N, W, H)
    (d / "intr.json").write_text(json.dumps({"K": K.tolist(), "width": W, "height": H}))
    return {
        "root": d,
        "ws": d / "ws",
        "frames": d / "frames",
        "poses": d / "poses.txt",
        "intr": d / "intr.json",
        "virt": d / "virt.obj",
    }


def run_cli(*args) -> int:
    """Exit code of `occlusar ARGS` run in this process."""
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
        raise SystemExit(0)
    return e.value.code


def composite_args(s, *extra) -> list:
    """`composite` of the small scene with its poses and intrinsics, plus `extra`."""
    return [
        "composite",
        s["frames"],
        "--virtual",
        s["virt"],
        "-w",
        s["ws"],
        "--poses-in",
        s["poses"],
        "--intrinsics",
        s["intr"],
        "--fps",
        "10",
        *extra,
    ]
