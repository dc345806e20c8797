"""composite records the camera it used: in its --poses file (a `# camera` comment line) and its stage
stats, so `export` takes that camera without --intrinsics."""

import json

import numpy as np
import pytest

from occlusar.camera import Camera
from occlusar.errors import InputError
from occlusar.poses_io import read_tum, read_tum_camera, write_tum
from occlusar.workspace import Workspace

from .conftest import H, K, N, W, composite_args, run_cli


def test_the_camera_line_round_trips_and_leaves_the_poses_alone(tmp_path):
    cam = Camera.from_K(K * [[1.01], [0.99], [1]], W, H, dist=(0.01, -0.002, 0.0, 0.0))
    wfc = [np.eye(4), None]
    write_tum(tmp_path / "a.txt", np.arange(2) / 10, wfc, camera=cam)
    write_tum(tmp_path / "b.txt", np.arange(2) / 10, wfc)
    assert read_tum_camera(tmp_path / "a.txt") == cam and read_tum_camera(tmp_path / "b.txt") is None
    (ta, pa), (tb, pb) = read_tum(tmp_path / "a.txt"), read_tum(tmp_path / "b.txt")
    assert np.array_equal(ta, tb) and np.array_equal(pa, pb, equal_nan=True)
    assert (tmp_path / "a.txt").read_text().splitlines()[1:] == (tmp_path / "b.txt").read_text().splitlines()
    (tmp_path / "c.txt").write_text('# camera {"K": "no"}\n0 0 0 0 0 0 0 1\n')
    with pytest.raises(InputError, match=r"c.txt: its '# camera' line is not a camera"):
        read_tum_camera(tmp_path / "c.txt")


def test_export_takes_the_camera_composite_recorded(small_scene, tmp_path):
    s = small_scene
    poses = tmp_path / "poses.txt"
    assert run_cli(*composite_args(s, "-o", tmp_path / "out", "--poses", poses)) == 0
    recorded = read_tum_camera(poses)
    assert np.allclose(recorded.K_colmap, K) and recorded.size == (W, H)
    assert Workspace(s["ws"]).stage("composite").stats["camera"] == recorded.to_json()
    assert len(read_tum(poses)[0]) == N
    # the workspace has no reconstruction: without the recorded camera, export would need --intrinsics
    assert run_cli("export", "-w", s["ws"], "--poses", poses, "--transforms", tmp_path / "t.json") == 0
    t = json.loads((tmp_path / "t.json").read_text())
    assert (t["w"], t["h"]) == (W, H) and np.isclose(t["fl_x"], K[0, 0]) and np.isclose(t["fl_y"], K[1, 1])
    stats = Workspace(s["ws"]).stage("export").stats
    assert stats["intrinsics_from"] == f"the poses file {poses}"
    # --intrinsics still wins
    (tmp_path / "other.json").write_text(json.dumps({"K": (K * [[2], [2], [1]]).tolist(), "width": W, "height": H}))
    assert (
        run_cli(
            "export",
            "-w",
            s["ws"],
            "--poses",
            poses,
            "--intrinsics",
            tmp_path / "other.json",
            "--transforms",
            tmp_path / "t2.json",
        )
        == 0
    )
    assert np.isclose(json.loads((tmp_path / "t2.json").read_text())["fl_x"], 2 * K[0, 0])
