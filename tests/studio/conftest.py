"""A generator scene as a reconstruction in arbitrary units, and a headless Chromium for the studio's page.

The workspace holds the scene's true cameras and mesh scaled by UNITS (as SfM would: right up to an unknown
scale), a mapping record and the alignment stage's frame (mode none), so the known distance has something
to make metric and every click has a true surface point under it. Chromium is Debian's (`make setup-browser`);
without it the browser tests skip, unless OCCLUSAR_REQUIRE_BROWSER=1 (CI) makes that a failure.
"""

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = os.environ.get("OCCLUSAR_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"]
UNITS = 0.37
"""Reconstruction units per metre of the fixture's workspace."""
VIEWPORT = {"width": 1100, "height": 600}


def _scaled_model(model, k: float):
    from occlusar.sfm.model import ImageModel, SparseModel

    images = {}
    for i, im in model.images.items():
        cfw = np.array(im.cam_from_world, float)
        cfw[:3, 3] *= k
        images[i] = ImageModel(im.image_id, im.name, im.camera_id, cfw, im.keypoints, im.point3D_ids)
    return SparseModel(
        model.cameras, images, model.point_ids, np.asarray(model.points_xyz) * k, model.points_rgb, model.points_error
    )


@pytest.fixture(scope="session")
def synth_scene(tmp_path_factory):
    """A small generator scene (6 photos, 6 video frames, 320x240)."""
    from occlusar.synth.generate import SynthConfig, generate_scene

    root = tmp_path_factory.mktemp("studio_scene") / "scene"
    generate_scene(
        root,
        SynthConfig(
            n_photos=6,
            photo_width=320,
            photo_height=240,
            n_frames=6,
            video_width=320,
            video_height=240,
            texture_px=256,
            rgbd=False,
            video_frames=False,
            truth_depth=False,
        ),
    )
    return root


@pytest.fixture(scope="session")
def units_workspace(synth_scene, tmp_path_factory):
    """(workspace root, truth mesh in metres): the scene reconstructed 'in UNITS per metre'."""
    import trimesh

    from occlusar.sfm.align import AlignConfig, run_alignment
    from occlusar.sfm.colmap_adapter import write_model
    from occlusar.synth.generate import read_truth
    from occlusar.synth.truth_workspace import truth_model
    from occlusar.workspace import Workspace

    ws = Workspace(tmp_path_factory.mktemp("studio_ws") / "ws")
    truth = read_truth(synth_scene)
    mesh = trimesh.load(truth.scene_ply, process=False)
    model = truth_model(truth.K_photos, truth.photo_size, truth.photos_world_from_cam, mesh, 2000)
    ws.images_dir.mkdir(parents=True, exist_ok=True)
    for name in truth.photos_world_from_cam:
        shutil.copy2(synth_scene / "photos" / name, ws.images_dir / name)
    with ws.run_stage("mapping", {"fixture": "truth cameras scaled"}, {}) as st:
        write_model(_scaled_model(model, UNITS), ws.sparse_dir)
        st.outputs = {"sparse": ws.sparse_dir}
    run_alignment(ws, AlignConfig("none"))
    ws.mesh_dir.mkdir(parents=True, exist_ok=True)
    units_mesh = mesh.copy()
    units_mesh.vertices = np.asarray(mesh.vertices) * UNITS
    units_mesh.export(ws.scene_ply)
    return ws.root, mesh


@pytest.fixture
def workspace_copy(units_workspace, tmp_path):
    """A fresh copy of the units workspace (for tests that write into it)."""
    root, mesh = units_workspace
    dst = tmp_path / "ws"
    shutil.copytree(root, dst)
    return dst, mesh


@pytest.fixture(scope="session")
def browser():
    """Playwright's Chromium driving Debian's /usr/bin/chromium (headless, software WebGL)."""
    if not Path(CHROMIUM).is_file():
        if os.environ.get("OCCLUSAR_REQUIRE_BROWSER") == "1":
            pytest.fail(f"OCCLUSAR_REQUIRE_BROWSER=1 but {CHROMIUM} is missing (make setup-browser)")
        pytest.skip(f"no browser at {CHROMIUM} (make setup-browser installs Debian's chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()
