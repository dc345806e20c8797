"""The dense half's stage names and the modules of its executor tasks, importable without the stages' libraries
(numba, SciPy, Open3D): `occlusar reconstruct` builds its options from them and starts its workers before SfM,
and imports the dense stages themselves beside COLMAP's mapper (pipeline/beside.py), off its start-up."""

from __future__ import annotations

DENSE_STAGES = ("undistort", "depth", "depth_filter", "mesh", "texture", "light")
TASK_MODULES = ("occlusar.dense.depth", "occlusar.dense.filtering", "occlusar.light.stage")
"""The modules of the executor's tasks (the per-view ones, and the light estimate made beside the texture
stage): `Executor(cfg, preload=TASK_MODULES).start()` has a local pool's workers import them while the caller
does other work (reconstruct: while SfM runs). pipeline/dense.py checks them against its tasks' functions."""
MAX_FACES = 300_000
"""The mesh stage's face limit by default (`mesh.MeshConfig.max_faces`, which a test keeps equal to it), for
reconstruct's --max-faces without importing the stage."""
