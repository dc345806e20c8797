"""The `light` reconstruct stage: the scene's light from the undistorted photos and the scene mesh.

`run_light(ws, LightConfig) -> LightResult` writes WS/light.json (`light.model`), resumable through
`Workspace.run_stage` (skipped when the mesh, the photos and the config are unchanged). It reads the mesh
stage's scene.ply and the undistorted views; the texture is not needed (the photos are read directly).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..camera import colmap_from_opencv
from ..dense.depth import load_image, undistorted_views
from ..errors import StageFailed
from ..workspace import Workspace, config_dict
from .estimate import EstimateConfig, estimate_light
from .model import SceneLight, read_light, to_linear, write_light
from .observe import exposure_factor, observe_view
from .visibility import ShadowRays

log = logging.getLogger(__name__)

STAGE = "light"
LIGHT_FILE = "light.json"


@dataclass(frozen=True)
class LightConfig:
    """Options of the light stage."""

    max_image_size: int = 640
    """Photos are read at most this large (longer side)."""
    per_view: int = 1500
    """Observations drawn per photo."""
    max_views: int = 60
    """At most this many photos (evenly spread over the set)."""
    seed: int = 0
    estimate: EstimateConfig = field(default_factory=EstimateConfig)


@dataclass(frozen=True)
class LightResult:
    """WS/light.json and the estimate it holds; `skipped` when the stage was already done."""

    path: Path
    light: SceneLight
    stats: dict
    skipped: bool = False


def light_path(ws: Workspace) -> Path:
    """WS/light.json."""
    return ws.root / LIGHT_FILE


def _inputs(ws: Workspace) -> dict:
    """The stage's inputs: the mesh's fingerprint and the undistorted photos' (None when there are none)."""
    undistort = ws.stage("undistort")
    photos_done = undistort is not None and undistort.status == "done"
    return {
        "mesh": ws.require("mesh", "the light stage").fingerprint,
        "undistort": undistort.fingerprint if photos_done else None,
    }


def light_pending(ws: Workspace, cfg: LightConfig = LightConfig(), force: bool = False) -> bool:
    """Whether `run_light` would estimate the light (not skip the stage as done): for starting the estimate
    beside other work only when it is needed."""
    rec = ws.stage(STAGE)
    return (
        force
        or rec is None
        or rec.status != "done"
        or rec.config != config_dict(cfg)
        or rec.inputs != _inputs(ws)
        or not light_path(ws).is_file()
    )


def workspace_light(ws: Workspace, cfg: LightConfig = LightConfig()) -> SceneLight:
    """The light of the workspace's mesh and photos, as the stage estimates it, writing nothing (the stage's
    work, so that it can run in another process beside the texture stage); `stats["wall_s"]` its time."""
    import trimesh

    t0 = time.perf_counter()
    mesh = trimesh.load(ws.output("mesh", "ply", "the light stage"), process=False)
    if len(mesh.faces) == 0:
        raise StageFailed("the scene mesh is empty: no light to estimate")
    if _inputs(ws)["undistort"] is None:
        light = light_from_vertex_colours(mesh, cfg)
    else:
        light = _light_from_views(ws, mesh, cfg)
    stats = dict(light.stats, wall_s=round(time.perf_counter() - t0, 2))
    return SceneLight(light.sh, light.keys, light.albedo_scale, stats)


def workspace_light_task(root: str, cfg: LightConfig) -> SceneLight:
    """`workspace_light` of the workspace at `root`, for `Executor.beside` (a top-level function). Open3D (its
    ray casts) is imported without its visualization package, as the command's own process has it from the
    mesh stage: a plain `import open3d` would load dash and plotly too (about 0.9 CPU-s)."""
    from ..mesh.open3d_import import open3d

    open3d()
    return workspace_light(Workspace(root), cfg)


def run_light(
    ws: Workspace,
    cfg: LightConfig = LightConfig(),
    force: bool = False,
    computed: Callable[[], SceneLight] | None = None,
) -> LightResult:
    """Estimate the light of the workspace's scene (module doc) and write WS/light.json.

    computed : returns the estimate made elsewhere (`workspace_light` beside the texture stage), called
    inside the stage, so that it is recorded, written and fails in the stage's order; None estimates here."""
    with ws.run_stage(STAGE, cfg, _inputs(ws), force=force) as st:
        if st.skipped:
            return LightResult(light_path(ws), read_light(light_path(ws)), st.record.stats, True)
        light = computed() if computed is not None else workspace_light(ws, cfg)
        write_light(light_path(ws), light)
        st.outputs = {"light": light_path(ws)}
        st.stats = light.stats
    return LightResult(light_path(ws), light, light.stats, False)


def _light_from_views(ws: Workspace, mesh, cfg: LightConfig) -> SceneLight:
    """The light from the workspace's undistorted photos (`light_from_photos`)."""
    views = list(undistorted_views(ws, cfg.max_image_size).values())
    views = [
        views[i] for i in np.unique(np.linspace(0, len(views) - 1, min(cfg.max_views, len(views))).round().astype(int))
    ]
    photos = [
        (
            colmap_from_opencv(v.K_opencv),
            v.cam_from_world,
            load_image(ws, v, grey=False),
            exposure_factor(ws.images_dir / v.name),
        )
        for v in views
    ]
    return light_from_photos(mesh.vertices, mesh.faces, photos, cfg)


def light_from_vertex_colours(mesh, cfg: LightConfig = LightConfig()) -> SceneLight:
    """The light from the mesh's vertex colours (a trimesh.Trimesh, world frame), with a warning: for a
    workspace without undistorted photos (e.g. a fused RGB-D mesh). The colours are the photos' radiance
    averaged onto the vertices, so shadow edges come out softer than in the photos. StageFailed when the
    mesh has no vertex colours either."""
    colours = getattr(mesh.visual, "vertex_colors", None) if mesh.visual.kind == "vertex" else None
    if colours is None or len(colours) != len(mesh.vertices):
        raise StageFailed(
            "the light stage needs the undistorted photos (run the undistort stage) or a mesh with vertex colours"
        )
    log.warning(
        "the light stage has no undistorted photos: estimating the light from the mesh's vertex colours "
        "(softer shadow edges: a less sure estimate)"
    )
    rng = np.random.default_rng(cfg.seed)
    n_max = cfg.per_view * cfg.max_views
    idx = rng.permutation(len(mesh.vertices))[:n_max]
    points = np.asarray(mesh.vertices, np.float64)[idx]
    normals = np.asarray(mesh.vertex_normals, np.float64)[idx]
    radiance = to_linear(np.asarray(colours)[idx, :3]).astype(np.float64)
    ok = (radiance.max(1) < 0.97) & np.all(np.isfinite(normals), axis=1)  # clipped colours say little
    points, normals, radiance = points[ok], normals[ok], radiance[ok]
    light = _estimate(ShadowRays(mesh.vertices, mesh.faces), radiance, points, normals, cfg)
    return SceneLight(light.sh, light.keys, light.albedo_scale, dict(light.stats, source="vertex colours"))


def light_from_photos(
    vertices: np.ndarray, faces: np.ndarray, photos: list, cfg: LightConfig = LightConfig()
) -> SceneLight:
    """The light of a mesh (vertices (V, 3), faces (F, 3), world frame) seen in `photos`: a list of
    (K (3, 3) COLMAP pixel convention, cam_from_world (4, 4), rgb (H, W, 3) uint8, EXIF exposure or None).

    Exposures are divided out relative to the photos' median (photos without one count as the median).
    Raises StageFailed when too few surface points are seen.
    """

    t0 = time.perf_counter()
    rays = ShadowRays(vertices, faces)
    known = [p[3] for p in photos if p[3]]
    ref = float(np.median(known)) if known else 1.0
    rng = np.random.default_rng(cfg.seed)
    obs = [
        observe_view(rays.caster, K, cfw, rgb, cfg.per_view, rng, (e / ref) if e else 1.0) for K, cfw, rgb, e in photos
    ]
    radiance, points, normals = (np.concatenate([o[k] for o in obs]) for k in range(3))
    t_obs = time.perf_counter() - t0
    light = _estimate(rays, radiance, points, normals, cfg)
    stats = dict(
        light.stats,
        views=len(photos),
        exif_exposure=len(known),
        observe_s=round(t_obs, 2),
        estimate_s=round(time.perf_counter() - t0 - t_obs, 2),
    )
    return SceneLight(light.sh, light.keys, light.albedo_scale, stats)


def _estimate(rays: ShadowRays, radiance: np.ndarray, points: np.ndarray, normals: np.ndarray, cfg: LightConfig):
    """`estimate_light` of surface samples (radiance (N, 3) linear, points and normals (N, 3) world frame), the
    key lights' visibility cast against the scene mesh in `rays`; StageFailed when it cannot be estimated."""
    offset = 2e-3 * _extent(points) if len(points) else 0.0
    try:
        return estimate_light(radiance, points, normals, shadow_visibility(rays, points, normals, offset), cfg.estimate)
    except ValueError as e:
        raise StageFailed(f"light estimate: {e}") from e


SOFT_SAMPLES = 16
"""Shadow rays per point, spread over the light's disc, for a key light of non-zero size."""


def shadow_visibility(rays: ShadowRays, points: np.ndarray, normals: np.ndarray, offset: float):
    """The estimate's `Visibility` of surface samples (points, normals (N, 3), world frame) against the mesh in
    `rays`, lifted `offset` along the normals: (keys, index (M,) or None) -> (K, M) float fraction seen.

    A key of size 0 (the direction and lamp searches) gets one hard shadow ray per point; a key with a size
    (the claimed one, in the fit of its ratio and the ambient) gets `SOFT_SAMPLES` rays over its disc, the
    penumbra the composite draws: with hard shadows the penumbra's points count as wholly lit or wholly
    shadowed, which pulls the fitted key towards the ambient."""

    def visibility(keys, idx=None):
        p, n = (points, normals) if idx is None else (points[idx], normals[idx])
        out = np.zeros((len(keys), len(p)))
        hard = [j for j, k in enumerate(keys) if k.size <= 0]
        if hard:  # one cast for all the hard keys (the searches score 25 at a time)
            out[hard] = rays.hard_visibility(p, n, [keys[j] for j in hard], offset=offset)
        for j, k in enumerate(keys):
            if k.size > 0:
                out[j] = rays.visibility(p, n, k, SOFT_SAMPLES, 0, offset)
        return out

    return visibility


def _extent(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.percentile(points, 95, 0) - np.percentile(points, 5, 0)))


def summary_rows(light: SceneLight) -> list[tuple[str, str]]:
    """Summary lines: what was found and how sure."""
    st = light.stats
    amb = light.ambient_mean
    rows = [("ambient", f"{amb[0]:.3f} {amb[1]:.3f} {amb[2]:.3f} (linear, {light.albedo_scale})")]
    if light.keys:
        k = light.keys[0]
        where = (
            f"point light at {np.round(k.position, 2).tolist()}"
            if k.kind == "point"
            else f"directional, towards {np.round(k.direction, 3).tolist()}"
        )
        rows.append(
            (
                "key light",
                f"{where}, {k.relative_to_ambient:.2f} x the ambient, colour "
                f"{np.round(k.colour, 2).tolist()}, confidence {k.confidence:.2f}",
            )
        )
    rows.append(("evidence", str(st.get("reason", ""))))
    return rows
