"""The dense half of `occlusar reconstruct`: undistort -> depth -> depth_filter -> mesh -> texture, resumable.

It lives here, not in dense/, because it runs the mesh stage too: mesh/ reads dense/'s outputs, and
dense/ does not import mesh/.

`run_dense(ws, DenseRunConfig(quality, max_faces, until, texture))` runs the stages in order (each skipped when
done with the same config and inputs) and stops after `until`; `texture=False` leaves the texture stage out.

The light stage reads the mesh and the photos, not the texture: when both are to run, its estimate is made in
one of the executor's worker processes while this one textures the mesh (`Executor.beside`; in this process,
in order, with one process or Dask), and the light stage records and writes it after the texture stage, so
the stages still finish, fail and resume in their order.
"""

from __future__ import annotations

import contextlib
import logging
import time
from dataclasses import dataclass, field

from ..console import summary
from ..dense.config import dense_config_for_quality
from ..dense.depth import run_depth
from ..dense.filtering import run_depth_filter
from ..dense.undistort import UndistortConfig, run_undistort
from ..executors import Executor
from ..light.stage import LightConfig, light_pending, run_light, workspace_light_task
from ..light.stage import summary_rows as light_rows
from ..mesh import MeshConfig, run_mesh
from ..mesh.texture import TextureConfig, run_texture
from ..workspace import Workspace
from .names import DENSE_STAGES, TASK_MODULES  # noqa: F401 - re-exported

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DenseRunConfig:
    """What `occlusar reconstruct` asks of the dense half; each stage's own config follows from it."""

    quality: str = "normal"
    """draft | normal | high: the depth stages' preset (`dense.config.dense_config_for_quality`)."""
    max_faces: int = MeshConfig.max_faces
    """The scene mesh is decimated to at most this many triangles (0 = keep all)."""
    until: str = "texture"
    """The last stage to run, one of DENSE_STAGES."""
    texture: bool = True
    """False leaves the texture stage out."""

    def __post_init__(self):
        if self.until not in DENSE_STAGES:
            raise ValueError(f"until must be one of {DENSE_STAGES}")

    def mesh_config(self) -> MeshConfig:
        """The mesh stage's config."""
        return MeshConfig(max_faces=self.max_faces)


@dataclass
class DenseRunResult:
    """Per-stage results (by stage name), wall times (s) and the stages skipped as already done."""

    results: dict = field(default_factory=dict)
    times: dict = field(default_factory=dict)
    skipped: list = field(default_factory=list)


def run_dense(
    ws: Workspace, cfg: DenseRunConfig = DenseRunConfig(), force: bool = False, executor: Executor | None = None
) -> DenseRunResult:
    """Run the dense stages up to and including `cfg.until`; the per-view work of depth and depth_filter on
    `executor` (default: a local process pool)."""
    dcfg = dense_config_for_quality(cfg.quality)
    mcfg = cfg.mesh_config()
    lcfg = LightConfig()
    light = None  # waits for the light's estimate when it was started beside the texture stage
    steps = {
        "undistort": lambda: run_undistort(ws, UndistortConfig(), force=force),
        "depth": lambda: run_depth(ws, dcfg, force=force, executor=executor),
        "depth_filter": lambda: run_depth_filter(ws, dcfg, force=force, executor=executor),
        "mesh": lambda: run_mesh(ws, mcfg, force=force),
        "texture": lambda: run_texture(ws, TextureConfig(), force=force, executor=executor),
        "light": lambda: run_light(ws, lcfg, force=force, computed=light),
    }
    out = DenseRunResult()
    with ws.write_lock("reconstruct"), contextlib.ExitStack() as stack:
        executor = executor or stack.enter_context(Executor(preload=TASK_MODULES)).start()  # one pool for both
        for name in DENSE_STAGES:
            if name == "texture" and not cfg.texture:  # the light stage reads the photos, not the texture
                if cfg.until == "texture":
                    break
                continue
            if name == "texture" and cfg.until == "light" and light_pending(ws, lcfg, force):
                light = executor.beside(workspace_light_task, str(ws.root), lcfg)
            t0 = time.perf_counter()
            res = steps[name]()
            out.results[name], out.times[name] = res, time.perf_counter() - t0
            if res.skipped:
                out.skipped.append(name)
            if name == cfg.until:
                break
    return out


def print_dense_summary(ws: Workspace, run: DenseRunResult) -> None:
    """Depth coverage, faces, outputs and per-stage time."""
    rows = []
    if "depth" in run.results:
        st = ws.stage("depth").stats
        rows.append(
            (
                "depth maps",
                f"{st['views']} views at {st['working_size'][0]}x{st['working_size'][1]}, "
                f"{100 * st['valid_fraction']:.0f}% of pixels",
            )
        )
    if "depth_filter" in run.results:
        rows.append(
            (
                "after consistency filter",
                f"{100 * ws.stage('depth_filter').stats['kept_fraction']:.0f}%"
                f" of pixels; previews in {ws.depth_previews_dir}",
            )
        )
    if "mesh" in run.results:
        st = ws.stage("mesh").stats
        rows.append(
            (
                "mesh",
                f"{st['faces']} faces, {st['vertices']} vertices ({st['components_removed']} small components removed)",
            )
        )
        rows.append(("outputs", f"{ws.scene_ply}, {ws.scene_obj}"))
    if "texture" in run.results:
        st = ws.stage("texture").stats
        rows.append(
            (
                "textured mesh",
                f"{ws.scene_textured_obj} ({st['pages']} page(s) "
                f"{' '.join(f'{w}x{h}' for w, h in st['page_sizes'])}, {st['patches']} patches "
                f"from {st['views_used']} photos)",
            )
        )
    if "light" in run.results:
        rows += [(f"light: {k}", v) for k, v in light_rows(run.results["light"].light)]
    for name, t in run.times.items():
        rows.append((f"time {name}", "skipped (done)" if name in run.skipped else f"{t:.1f} s"))
    summary("Dense + mesh", rows)
