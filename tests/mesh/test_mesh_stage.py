"""The mesh stage reads the depth maps depth_filter recorded, never a folder listing."""

import shutil

import pytest

from occlusar.mesh import MeshConfig, run_mesh
from occlusar.pipeline.dense import DenseRunConfig, run_dense
from occlusar.synth.generate import SynthConfig, generate_scene
from occlusar.synth.truth_workspace import truth_workspace
from occlusar.workspace import Workspace


@pytest.mark.slow
def test_depth_map_left_from_an_earlier_run_is_not_fused(tmp_path):
    scene = tmp_path / "scene"
    generate_scene(
        scene,
        SynthConfig(
            n_photos=6,
            n_frames=1,
            rgbd=False,
            video_frames=False,
            photo_width=320,
            photo_height=240,
            texture_px=256,
            truth_depth=False,
        ),
    )
    ws = Workspace(tmp_path / "ws")
    truth_workspace(scene, ws)
    run_dense(ws, DenseRunConfig("draft", max_faces=20_000))
    views = ws.stage("mesh").stats["views"]
    assert views == 6
    # a photo removed since an earlier run: its filtered depth map is still in the folder
    depth_dir = ws.filtered_depth_path("photo_000.jpg").parent
    shutil.copy(depth_dir / "photo_000.npz", depth_dir / "photo_removed.npz")
    res = run_mesh(ws, MeshConfig(max_faces=20_000), force=True)
    assert res.stats["views"] == views
    assert not res.skipped
