"""A small tracked scene for the export tests: a reconstruction-like workspace, a video, poses, a y-up OBJ.

The camera has a principal point off the image centre and fx != fy, so a lens-shift or pixel-aspect
mistake shows; frame 3 (index 3, frame number 4) has no pose.
"""

import json
import os
import shutil
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh

from occlusar.geometry import cam_from_world_looking_at, invert
from occlusar.mesh.stage import write_mesh
from occlusar.poses_io import write_tum
from occlusar.video_io import VideoWriter
from occlusar.view.offscreen import Renderer
from tests.cli_runner import run_cli  # noqa: F401 - the export tests take it from here
from tests.render.conftest import box, floor_and_pillar  # noqa: F401 - the render tests' scene pieces

W, H, N = 480, 360, 8
K = np.array([[430.0, 0.0, 251.3], [0.0, 446.0, 170.6], [0.0, 0.0, 1.0]])
LOST = 3
PLACEMENT_ARGS = ["--at", "0.45,0.25,0", "--yaw", "30", "--obj-up", "y", "--anchor", "base"]


def cams_from_world():
    """(N, 4, 4) cam_from_world of an orbit around the pillar, looking slightly down."""
    return [
        cam_from_world_looking_at([2.4 * np.sin(a), -2.4 * np.cos(a), 1.1 + 0.2 * a], [0.1, 0.0, 0.35])
        for a in np.linspace(-0.6, 0.5, N)
    ]


@pytest.fixture(scope="module")
def blender():
    """The blender executable; the test is skipped without it, and fails when OCCLUSAR_REQUIRE_BLENDER is set."""
    exe = shutil.which("blender")
    if exe is None:
        if os.environ.get("OCCLUSAR_REQUIRE_BLENDER"):
            pytest.fail("blender is not installed but OCCLUSAR_REQUIRE_BLENDER is set (run make setup-blender)")
        pytest.skip("blender is not installed (make setup-blender)")
    return exe


@pytest.fixture(scope="module")
def tracked_scene(tmp_path_factory, floor_and_pillar):  # noqa: F811 - the fixture
    """dict: root, ws, video, poses, intr (JSON), virt (y-up OBJ), cfw (N cam_from_world), mesh (trimesh)."""
    d = tmp_path_factory.mktemp("export_scene")
    ws = d / "ws"
    (ws / "mesh").mkdir(parents=True)
    real = floor_and_pillar.copy()
    m = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.asarray(real.vertices, float)),
        o3d.utility.Vector3iVector(np.asarray(real.faces, np.int32)),
    )
    colours = np.asarray(real.visual.vertex_colors, float)[:, :3] / 255.0
    m.vertex_colors = o3d.utility.Vector3dVector(colours)
    m.compute_vertex_normals()
    write_mesh(m, ws / "mesh" / "scene.ply", ws / "mesh" / "scene.obj")
    # the virtual object: a 0.3 x 0.5 x 0.2 m box in y-up coordinates (Blender's OBJ export), not at its origin
    virt = trimesh.creation.box([0.3, 0.5, 0.2])
    virt.apply_translation([0.1, 0.4, -0.05])
    virt.visual.face_colors = [60, 90, 220, 255]
    virt.export(d / "virt.obj")
    cfw = cams_from_world()
    with Renderer(W, H) as r, VideoWriter(d / "video.mp4", 10.0, W, H) as vw:
        r.add_mesh("real", real)
        for c in cfw:
            vw.write(r.render(K, c, W, H)[0])
    wfc = [invert(c) for c in cfw]
    wfc[LOST] = None
    write_tum(d / "poses.txt", np.arange(N) / 10.0, wfc)
    (d / "intr.json").write_text(json.dumps({"K": K.tolist(), "width": W, "height": H}))
    return {
        "root": d,
        "ws": ws,
        "video": d / "video.mp4",
        "poses": d / "poses.txt",
        "intr": d / "intr.json",
        "virt": d / "virt.obj",
        "cfw": cfw,
        "mesh": real,
    }


def export(s, *outputs) -> int:
    """Run `occlusar export` on the tracked scene with the test placement and `outputs` options."""
    return run_cli(
        "export",
        "-w",
        s["ws"],
        "--poses",
        s["poses"],
        "--video",
        s["video"],
        "--intrinsics",
        s["intr"],
        "--virtual",
        s["virt"],
        *PLACEMENT_ARGS,
        *outputs,
    )


def placed_virtual(s) -> np.ndarray:
    """world_from_object (4, 4) of the test placement, by composite's placement code."""
    from occlusar.render.placement import scene_from_object
    from occlusar.render.virtual import load_virtual

    bounds = load_virtual(s["virt"]).scene.bounds
    return scene_from_object(np.eye(4), np.array([0.45, 0.25, 0.0]), 30.0, "y", "m", bounds=bounds)


@pytest.fixture(scope="module")
def exported(tracked_scene):
    """The tracked scene exported to every format once: dict of output paths."""
    out = Path(tracked_scene["root"]) / "out"
    out.mkdir()
    paths = {
        "blender": out / "scene.py",
        "chan": out / "cam.chan",
        "gltf": out / "scene.glb",
        "transforms": out / "ns" / "transforms.json",
    }
    code = export(
        tracked_scene,
        "--blender",
        paths["blender"],
        "--chan",
        paths["chan"],
        "--gltf",
        paths["gltf"],
        "--transforms",
        paths["transforms"],
    )
    assert code == 0
    return paths
