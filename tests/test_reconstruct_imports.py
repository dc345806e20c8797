"""reconstruct's start-up imports: the command's module loads none of the dense stages' libraries (they are
imported beside COLMAP's mapper), and the task modules its workers preload and its --max-faces default are the dense stages' own."""

from __future__ import annotations

import subprocess
import sys

from occlusar.dense.depth import run_depth
from occlusar.dense.filtering import run_depth_filter
from occlusar.light.stage import run_light
from occlusar.mesh import MeshConfig
from occlusar.pipeline import dense, names

HEAVY = ("numba", "scipy.sparse", "open3d", "trimesh", "occlusar.pipeline.dense", "occlusar.mesh.stage")


def test_task_modules_are_the_dense_tasks_modules():
    assert names.TASK_MODULES == (run_depth.__module__, run_depth_filter.__module__, run_light.__module__)
    assert dense.TASK_MODULES is names.TASK_MODULES and dense.DENSE_STAGES is names.DENSE_STAGES
    assert names.MAX_FACES == MeshConfig.max_faces


def test_reconstruct_command_imports_no_dense_stage_library():
    code = (
        f"import sys; import occlusar.commands.reconstruct; print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "", f"occlusar.commands.reconstruct imports {out.strip()} at start-up"
