"""A tracking map from a mesh alone (a model target): SIFT on rendered views around the mesh, 3D by ray casting.

The mesh must carry appearance (an OBJ texture through its MTL, or vertex colours): views are rendered
unlit (`view.offscreen.Renderer`, one OffscreenRenderer for all views) from directions spread over a
sphere around the mesh at several distances (`view_sphere`), SIFT is detected on each render, and every
keypoint gets its 3D point by casting its ray onto the mesh (`view.raycast.MeshCaster.front_depth`: exact,
where the rendered depth buffer is sampled off the pixel centre); keypoints on depth edges, at grazing angles or whose ray disagrees with the
rendered depth (a hidden surface) are dropped. Observations of one surface point from several views are
merged into one map point, so the tracker's ratio test (best match against the best *other* point) does
not reject them as ambiguous.

The map is saved in a map folder (a `Workspace`: by default beside the mesh), its file named by the
content digest of the mesh files (OBJ, MTL, textures) and the options, so a second run loads it.
"""

from __future__ import annotations

import hashlib
import logging
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import remove_stale_temporaries
from ..console import progress
from ..errors import InputError, StageFailed
from ..view.offscreen import Renderer
from ..view.raycast import MeshCaster
from ..workspace import Workspace, config_dict, digest
from .features import detect_sift
from .map import MAP_VERSION, TrackingMap
from .view_sphere import surface_centre_and_extent, view_poses

log = logging.getLogger(__name__)

STAGE = "tracking_map"
MAP_DIR_SUFFIX = "_occlusar_map"


@dataclass
class MeshMapConfig:
    """Options of the map rendered from a mesh."""

    directions: int = 32
    """View directions spread over the sphere around the mesh (about 36 degrees apart)."""
    distances: tuple[float, ...] = (0.7, 1.2, 2.0, 3.4)
    """Camera distances from the mesh's centre, in units of its size (median distance of its surface from
    its centre): from close-ups to the whole of a facade photographed from across a square."""
    width: int = 640
    height: int = 480
    fov_deg: float = 60.0
    """Horizontal field of view of the rendered views."""
    features: int = 1500
    """SIFT features detected per view."""
    min_coverage: float = 0.2
    """A view whose render covers less of the image than this is skipped."""
    min_cos: float = 0.2
    """Keypoints on surfaces seen more obliquely than this (|cos| of ray and normal) are dropped."""
    merge_px: float = 1.5
    """Observations whose 3D points lie within this many pixels' footprint become one map point ..."""
    merge_desc: float = 260.0
    """... when their descriptors (uint8 RootSIFT) are closer than this."""


@dataclass(frozen=True)
class MeshMap:
    """A map built (or loaded) for a mesh: the map, its file, and how it came about."""

    tmap: TrackingMap
    path: Path
    built: bool
    seconds: float
    stats: dict = field(default_factory=dict)
    source: Path | None = None
    """The mesh file the map was rendered from (`map_source`: the textured one beside a vertex-coloured mesh)."""


# ---- the mesh ------------------------------------------------------------------------------------


def mesh_files(path: Path) -> list[Path]:
    """The mesh file and, for an OBJ, its MTL files and the texture images they name (those that exist)."""
    path = Path(path)
    out = [path]
    if path.suffix.lower() != ".obj":
        return out
    mtls = []
    with open(path, "rb") as f:
        for raw in f:
            if raw.startswith(b"mtllib"):
                mtls += [path.parent / n for n in raw.decode("utf-8", "replace").split()[1:]]
    for mtl in (m for m in mtls if m.is_file()):
        out.append(mtl)
        for line in mtl.read_text(errors="replace").splitlines():
            m = re.match(r"\s*map_\w+\s+(?:-\S+\s+\S+\s+)*(.+?)\s*$", line)
            if m and (mtl.parent / m.group(1)).is_file():
                out.append(mtl.parent / m.group(1))
    return out


def map_source(mesh_path: Path) -> Path:
    """The mesh to render the map from: `mesh_path`, or the textured OBJ beside it (`<stem>_textured.obj`, as
    `occlusar reconstruct` writes mesh/scene_textured.obj beside mesh/scene.obj and scene.ply) when
    `mesh_path` is a PLY or an OBJ naming no material library, i.e. coloured per vertex at most.

    The same reconstruction in the same frame, but one colour per vertex blurs the colours to the vertex
    spacing: on held-out generator scenes the vertex-coloured mesh tracks 0.15-0.20 deg and 10-12 mm where
    its texture tracks 0.04 deg and 2 mm (docs/mesh-alone.md)."""
    mesh_path = Path(mesh_path)
    textured = mesh_path.with_name(f"{mesh_path.stem}_textured.obj")
    if mesh_path.suffix.lower() not in (".obj", ".ply") or not textured.is_file():
        return mesh_path
    if mesh_path.suffix.lower() == ".obj" and _names_materials(mesh_path):
        return mesh_path
    if not _names_materials(textured) or missing_appearance_files(textured):  # no usable texture: as given
        return mesh_path
    return textured


def _names_materials(obj: Path) -> bool:
    """Whether the OBJ file has an mtllib line."""
    with open(obj, "rb") as f:
        return any(raw.startswith(b"mtllib") for raw in f)


def content_digest(paths: list[Path]) -> str:
    """sha1 of the files' names and bytes (a copied or touched mesh keeps its map; an edited one does not)."""
    h = hashlib.sha1()
    for p in paths:
        h.update(Path(p).name.encode())
        with open(p, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()[:16]


def load_mesh(path: Path):
    """The mesh file as a trimesh.Scene (textures and colours kept); InputError when it is unusable."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError(f"mesh {path} does not exist")
    try:
        scene = trimesh.load(str(path), force="scene", process=False)
    except Exception as e:  # trimesh raises many types for garbage input
        raise InputError(f"cannot load mesh {path}: {e.__class__.__name__}: {e}") from e
    if not any(len(g.faces) for g in scene.geometry.values() if hasattr(g, "faces")):
        raise InputError(f"mesh {path} has no triangles")
    return scene


def appearance(scene) -> str | None:
    """'texture' or 'vertex colours' when some part of the mesh varies in colour, else None."""
    for g in scene.geometry.values():
        vis = getattr(g, "visual", None)
        if vis is None:
            continue
        if vis.kind == "texture":
            img = getattr(vis.material, "image", None) or getattr(vis.material, "baseColorTexture", None)
            if img is not None and vis.uv is not None and np.asarray(img).std() > 2.0:
                return "texture"
        elif vis.kind in ("vertex", "face"):
            c = np.asarray(vis.vertex_colors if vis.kind == "vertex" else vis.face_colors)[:, :3].astype(float)
            if len(c) and np.ptp(c, axis=0).max() > 8:
                return "vertex colours"
    return None


def blur_note(scene, mesh_path: Path) -> str:
    """Why a vertex-coloured mesh may give too few features to track ('' for a textured one): it has one colour
    per vertex, so its colours are as blurred as its vertices are spaced (measured here: the median edge
    length against the mesh's size); names a textured mesh beside it (a reconstruction's scene_textured.obj)."""
    if appearance(scene) != "vertex colours":
        return ""
    V, F = triangles(scene)
    edges = np.linalg.norm(V[F[:, [1, 2, 0]]] - V[F], axis=2)
    _, extent = surface_centre_and_extent(V, F)
    spacing = float(np.median(edges))
    textured = Path(mesh_path).with_name(f"{Path(mesh_path).stem}_textured.obj")
    return (
        f"mesh {mesh_path} is vertex-coloured, one colour per {spacing:.3g} units (median vertex spacing, "
        f"{100 * spacing / max(extent, 1e-12):.3g} % of its size): too blurred to track; track with a textured mesh"
        + (f" ({textured})" if textured.is_file() else "")
    )


def triangles(scene) -> tuple[np.ndarray, np.ndarray]:
    """All triangles of the scene in its world frame: vertices (V, 3) float64, faces (F, 3) int64."""
    vs, fs, base = [], [], 0
    for node in scene.graph.nodes_geometry:
        T, name = scene.graph[node]
        g = scene.geometry[name]
        if not hasattr(g, "faces") or len(g.faces) == 0:
            continue
        v = np.asarray(g.vertices, float) @ T[:3, :3].T + T[:3, 3]
        vs.append(v)
        fs.append(np.asarray(g.faces, np.int64) + base)
        base += len(v)
    return np.concatenate(vs), np.concatenate(fs)


def missing_appearance_files(path: Path) -> list[tuple[str, str]]:
    """The material libraries (mtllib) and colour textures (map_Kd) an OBJ names that do not exist, as
    ("material library" | "texture", name as written); [] for other formats."""
    path = Path(path)
    if path.suffix.lower() != ".obj":
        return []
    missing, libs = [], []
    with open(path, "rb") as f:
        for raw in f:
            if raw.startswith(b"mtllib"):
                libs += raw.decode("utf-8", "replace").split()[1:]
    for name in libs:
        mtl = path.parent / name
        if not mtl.is_file():
            missing.append(("material library", name))
            continue
        for line in mtl.read_text(errors="replace").splitlines():
            m = re.match(r"\s*map_Kd\s+(?:-\S+\s+\S+\s+)*(.+?)\s*$", line)
            if m and not (mtl.parent / m.group(1)).is_file() and ("texture", m.group(1)) not in missing:
                missing.append(("texture", m.group(1)))
    return missing


def _missing_text(missing: list[tuple[str, str]]) -> str:
    """'texture scene_0.jpg, which is missing' (or several) from `missing_appearance_files`."""
    names = ", ".join(f"{kind} {name}" for kind, name in missing[:3])
    names += f" and {len(missing) - 3} more" if len(missing) > 3 else ""
    return f"{names}, which {'is' if len(missing) == 1 else 'are'} missing"


# ---- the map -------------------------------------------------------------------------------------


def render_K(cfg: MeshMapConfig) -> np.ndarray:
    """K (3, 3) of the rendered views, COLMAP's pixel convention (principal point at the image centre)."""
    f = 0.5 * cfg.width / np.tan(np.radians(cfg.fov_deg) / 2)
    return np.array([[f, 0.0, cfg.width / 2], [0.0, f, cfg.height / 2], [0.0, 0.0, 1.0]])


def _view_observations(
    rgb: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    cam_from_world: np.ndarray,
    caster: MeshCaster,
    cfg: MeshMapConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SIFT of one rendered view with their 3D points: xy (N, 2) COLMAP px, desc (N, 128) uint8, X (N, 3) world."""
    xy, desc = detect_sift(rgb, cfg.features)
    h, w = depth.shape
    ij = np.floor(xy).astype(int)  # COLMAP convention: pixel i spans [i, i+1)
    ok = (ij[:, 0] >= 1) & (ij[:, 1] >= 1) & (ij[:, 0] < w - 1) & (ij[:, 1] < h - 1)
    xy, desc, ij = xy[ok], desc[ok], ij[ok]
    win = np.stack([depth[ij[:, 1] + dy, ij[:, 0] + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], 1)
    zr = depth[ij[:, 1], ij[:, 0]]
    z, cos = caster.front_depth(K, cam_from_world, xy)
    good = (win.min(1) > 0) & (win.max(1) - win.min(1) < 0.02 * np.maximum(zr, 1e-6))  # no depth edge
    good &= (z > 0) & (np.abs(z - zr) < 0.015 * np.maximum(zr, 1e-6))  # the ray hits the surface drawn there
    good &= cos >= cfg.min_cos
    xy, desc, z = xy[good], desc[good], z[good]
    Xc = (np.c_[xy, np.ones(len(xy))] @ np.linalg.inv(K).T) * z[:, None]
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    return xy, desc, (Xc - t) @ R


def merge_observations(X: np.ndarray, desc: np.ndarray, radius: np.ndarray, max_desc: float) -> np.ndarray:
    """Point id (O,) int32 per observation: observations closer than both radii (O,) in 3D and `max_desc`
    in descriptor space are one point (connected components)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(X)
    pairs = cKDTree(X).query_pairs(float(radius.max()) if n else 0.0, output_type="ndarray")
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        near = np.linalg.norm(X[i] - X[j], axis=1) < np.minimum(radius[i], radius[j])
        i, j = i[near], j[near]
        d = np.linalg.norm(desc[i].astype(np.float32) - desc[j].astype(np.float32), axis=1)
        i, j = i[d < max_desc], j[d < max_desc]
    else:
        i = j = np.zeros(0, int)
    graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return labels.astype(np.int32)


def map_from_mesh(scene, cfg: MeshMapConfig, renderer=None, mesh_path: Path | None = None) -> tuple[TrackingMap, dict]:
    """The tracking map of a trimesh.Scene with appearance (read from `mesh_path`, named in errors), and stats
    (views rendered / used, points)."""
    V, F = triangles(scene)
    centre, extent = surface_centre_and_extent(V, F)
    poses = view_poses(centre, extent, cfg.directions, tuple(cfg.distances))
    K = render_K(cfg)
    caster = MeshCaster(V, F)
    own = renderer is None
    r = Renderer(cfg.width, cfg.height) if own else renderer
    views, xys, descs, Xs, radii, obs_image = [], [], [], [], [], []
    try:
        r.add_mesh("mesh_map_target", scene)
        for cfw in progress(poses, desc="mesh map views", unit="view"):
            rgb, depth = r.render(
                K,
                cfw,
                cfg.width,
                cfg.height,
                only=["mesh_map_target"],
                flat=True,
                znear=0.01 * extent,
                zfar=100.0 * extent,
            )
            if (depth > 0).mean() < cfg.min_coverage:
                continue
            xy, desc, X = _view_observations(rgb, depth, K, cfw, caster, cfg)
            if len(xy) < 20:
                continue
            z = (X @ cfw[:3, :3].T + cfw[:3, 3])[:, 2]
            xys.append(xy)
            descs.append(desc)
            Xs.append(X)
            radii.append(cfg.merge_px * z / K[0, 0])
            obs_image.append(np.full(len(xy), len(views)))
            views.append(cfw)
    finally:
        r.remove_mesh("mesh_map_target")
        if own:
            r.close()
    if len(views) < 2:
        note = blur_note(scene, mesh_path) if mesh_path is not None else ""
        raise StageFailed(
            f"mesh map: only {len(views)} rendered views show enough texture to track; "
            + (note or "is the mesh textured or coloured?")
        )
    X, desc = np.concatenate(Xs), np.concatenate(descs)
    labels = merge_observations(X, desc, np.concatenate(radii), cfg.merge_desc)
    n_pts = int(labels.max()) + 1
    cnt = np.bincount(labels, minlength=n_pts)
    pts = np.zeros((n_pts, 3))
    np.add.at(pts, labels, X)
    pts /= cnt[:, None]
    tmap = TrackingMap(
        points_xyz=pts,
        obs_point=labels,
        obs_image=np.concatenate(obs_image).astype(np.int32),
        obs_xy=np.concatenate(xys).astype(np.float32),
        obs_desc=desc.astype(np.uint8),
        image_names=np.array([f"view_{k:03d}" for k in range(len(views))]),
        image_cam_from_world=np.array(views, float),
        image_K=np.repeat(K[None], len(views), 0),
        image_size=np.tile([cfg.width, cfg.height], (len(views), 1)).astype(np.int64),
        camera_K=K,
        camera_size=np.array([cfg.width, cfg.height], np.int64),
    )
    stats = {
        "views_rendered": len(poses),
        "views_used": len(views),
        "points": n_pts,
        "observations": len(labels),
        "centre": [round(float(c), 4) for c in centre],
        "extent": round(extent, 4),
    }
    return tmap, stats


# ---- the map folder ------------------------------------------------------------------------------


def default_map_dir(mesh_path: Path) -> Path:
    """MESH_occlusar_map/ beside the mesh file."""
    mesh_path = Path(mesh_path).resolve()
    return mesh_path.parent / f"{mesh_path.stem}{MAP_DIR_SUFFIX}"


def open_map_dir(mesh_path: Path, map_dir: Path | None = None) -> Workspace:
    """The map folder of a mesh (`map_dir` or the default beside it) as a Workspace; InputError if unwritable."""
    root = Path(map_dir) if map_dir is not None else default_map_dir(mesh_path)
    try:
        return Workspace(root)
    except PermissionError as e:
        raise InputError(f"cannot write the map folder {root} ({e.strerror}); choose one with --map-dir") from e


def build_mesh_map(
    mesh_path: Path, ws: Workspace, cfg: MeshMapConfig | None = None, force: bool = False, renderer=None
) -> MeshMap:
    """The tracking map of the mesh file, loaded from the map folder `ws` when one was built from the same
    mesh files (by content) and options, else built and saved there (stage `tracking_map` in its manifest).
    `cfg` None: the map last built there for this mesh, whatever its options (what `track` made is what
    `composite` uses), else one with the default options.

    InputError when the mesh has no appearance (a map needs texture or colours to detect features on), naming
    the material library or texture its OBJ names that is missing when that is why. The map is rendered from
    `map_source(mesh_path)`: a reconstruction's textured mesh rather than its vertex-coloured one.
    """
    mesh_path = Path(mesh_path)
    if not mesh_path.is_file():
        raise InputError(f"mesh {mesh_path} does not exist")
    given, mesh_path = mesh_path, map_source(mesh_path)
    if mesh_path != given:
        log.info("mesh map: from %s, the textured mesh beside %s (sharper than vertex colours)", mesh_path, given)
    t0 = time.perf_counter()
    mesh_digest = content_digest(mesh_files(mesh_path))
    rec = ws.stage(STAGE)
    if cfg is None and not force and rec is not None and rec.status == "done" and rec.inputs.get("mesh") == mesh_digest:
        last = ws.path(rec.outputs["map"])
        if last.is_file():
            try:
                tmap = TrackingMap.load(last)
                log.info("mesh map: loaded %s (%d points)", last, tmap.n_points)
                return MeshMap(tmap, last, False, time.perf_counter() - t0, {"points": tmap.n_points}, mesh_path)
            except InputError as e:
                log.warning("rebuilding the mesh map: %s", e)
    cfg = cfg or MeshMapConfig()
    config = {"version": MAP_VERSION, **config_dict(cfg)}
    key = digest({"mesh": mesh_digest, "config": config})
    path = ws.tracking_dir / f"mesh_map_{key}.npz"
    if ws.tracking_dir.is_dir():
        remove_stale_temporaries(ws.tracking_dir)
    if path.is_file() and not force:
        try:
            tmap = TrackingMap.load(path)
            log.info("mesh map: loaded %s (%d points)", path, tmap.n_points)
            return MeshMap(tmap, path, False, time.perf_counter() - t0, {"points": tmap.n_points}, mesh_path)
        except InputError as e:  # a damaged or old map is rebuilt
            log.warning("rebuilding the mesh map: %s", e)
    missing = missing_appearance_files(mesh_path)
    if missing:  # without them trimesh draws a default 2 x 2 texture: nothing of the scene to track
        raise InputError(f"mesh {mesh_path} names {_missing_text(missing)}: restore it to track with this mesh")
    scene = load_mesh(mesh_path)
    if appearance(scene) is None:
        raise InputError(
            f"mesh {mesh_path} has no appearance (no texture, no vertex colours, or all one colour): "
            "tracking with a mesh alone needs a textured or coloured mesh"
        )
    with ws.run_stage(STAGE, {**config, "mesh": str(mesh_path.resolve())}, {"mesh": mesh_digest}, force=True) as st:
        tmap, stats = map_from_mesh(scene, cfg, renderer, mesh_path)
        ws.tracking_dir.mkdir(parents=True, exist_ok=True)
        tmap.save(path)
        st.outputs = {"map": path}
        st.stats = stats
    log.info(
        "mesh map: %d of %d views, %d points, %d observations -> %s",
        stats["views_used"],
        stats["views_rendered"],
        stats["points"],
        stats["observations"],
        path,
    )
    return MeshMap(tmap, path, True, time.perf_counter() - t0, stats, mesh_path)
