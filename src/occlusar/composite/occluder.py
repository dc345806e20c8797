"""The occluder: the scene mesh drawn as the composite's depth mask, loaded, decimated and cached."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, remove_stale_temporaries
from ..errors import InputError
from ..mesh.filtering import decimate
from ..workspace import Workspace

log = logging.getLogger(__name__)


def scene_mesh_path(ws: Workspace, override: Path | None) -> Path:
    """`override` or the workspace's mesh/scene.ply, which must exist (InputError naming what to run)."""
    path = Path(override) if override else ws.scene_ply
    if not path.is_file():
        if override:
            raise InputError(f"scene mesh {path} does not exist")
        raise InputError(
            f"workspace {ws.root} has no scene mesh ({path.relative_to(ws.root)}); "
            "run `occlusar reconstruct` first, or pass --mesh"
        )
    return path


def _used_finite(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Whether every vertex (V, 3) that a face (F, 3) uses has finite coordinates (unused ones may not).
    A mask of the used vertices, not np.unique: that imports numpy.ma on the first frame's path."""
    used = np.zeros(len(vertices), bool)
    used[np.asarray(faces).ravel()] = True
    return bool(np.all(np.isfinite(np.asarray(vertices)[used])))


def load_scene_mesh(ws: Workspace, override: Path | None):
    """(trimesh.Trimesh, its path): `override` or the workspace's mesh/scene.ply; InputError if unusable."""
    import trimesh

    path = scene_mesh_path(ws, override)
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:
        raise InputError(f"cannot load scene mesh {path}: {e.__class__.__name__}: {e}") from e
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(f"scene mesh {path} has no triangles")
    faces, vertices = np.asarray(mesh.faces), np.asarray(mesh.vertices)
    if faces.min() < 0 or faces.max() >= len(vertices):  # trimesh keeps them with process=False
        raise InputError(
            f"scene mesh {path}: a face refers to vertex {int(faces.max())}, but there are {len(vertices)} vertices"
        )
    if not _used_finite(vertices, faces):  # float32 overflow reads as inf
        raise InputError(f"scene mesh {path} has non-finite vertex coordinates")
    return mesh, path


def decimate_occluder(mesh, max_faces: int):
    """`mesh` (trimesh.Trimesh) with at most `max_faces` triangles (mesh.filtering's quadric decimation).

    Depth-only drawing needs no more triangles than keep its silhouettes: a reconstruction's 300k faces
    cost the software rasteriser several ms a 720p frame more than 60k, with nearly the same masks.
    Returns `mesh` itself when it is small or `max_faces` <= 0.
    """
    import open3d as o3d
    import trimesh

    if max_faces <= 0 or len(mesh.faces) <= max_faces:
        return mesh
    m = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.asarray(mesh.vertices, np.float64)),
        o3d.utility.Vector3iVector(np.asarray(mesh.faces, np.int32)),
    )
    d = decimate(m, max_faces)
    out = trimesh.Trimesh(np.asarray(d.vertices), np.asarray(d.triangles), process=False)
    log.info("occluder mesh decimated from %d to %d faces", len(mesh.faces), len(out.faces))
    return out


def cached_occluder(ws: Workspace, mesh, mesh_path: Path, max_faces: int):
    """`decimate_occluder(mesh, max_faces)`, kept in the workspace (`ws.occluder_path`) for the next run."""
    if max_faces <= 0 or len(mesh.faces) <= max_faces:
        return mesh
    path = ws.occluder_path(mesh_path, max_faces)
    if path.parent.is_dir():  # a composite killed while writing the cache left its temporary
        remove_stale_temporaries(path.parent)
    if path.is_file():
        try:
            cached = _read_cache(path, max_faces)
            if cached is not None:
                return cached
        except Exception as e:  # a damaged cache is rebuilt
            log.warning("ignoring the cached occluder %s: %s", path, e)
    out = decimate_occluder(mesh, max_faces)
    path.parent.mkdir(parents=True, exist_ok=True)
    for old in path.parent.glob(f"occluder_{max_faces}_*.ply"):  # caches of earlier meshes
        old.unlink(missing_ok=True)
    with atomic_path(path) as tmp:
        out.export(str(tmp), file_type="ply")
    # this run draws the cache as every later run reads it: the decimation's float64 vertices are not the
    # file's float32 ones (the first run's scene bounds, depth range and shadows' depths would differ)
    cached = _read_cache(path, max_faces)
    return cached if cached is not None else out


def _read_cache(path: Path, max_faces: int):
    """The cached occluder (trimesh.Trimesh) at `path`, None when it is not a usable one."""
    import trimesh

    cached = trimesh.load(str(path), force="mesh", process=False)
    return cached if isinstance(cached, trimesh.Trimesh) and 0 < len(cached.faces) <= max_faces else None


def load_occluder(ws: Workspace, override: Path | None, max_faces: int):
    """(occluder mesh, scene mesh path, faces before decimation) for the composite's depth mask: a plain
    binary PLY (and its decimated copy, once cached) read with numpy (`render.ply_arrays.MeshArrays`:
    vertices, faces, bounds), anything else a trimesh."""
    plain = _plain_occluder(ws, scene_mesh_path(ws, override), max_faces)
    if plain is not None:
        return plain
    mesh, path = load_scene_mesh(ws, override)
    occluder = cached_occluder(ws, mesh, path, max_faces)
    # a cache written just now: read as the next run reads it (the same arrays, so the same pixels)
    plain = _plain_occluder(ws, path, max_faces)
    return plain if plain is not None else (occluder, path, len(mesh.faces))


def _plain_occluder(ws: Workspace, path: Path, max_faces: int):
    """`load_occluder`'s answer read without trimesh, or None (another format, a bad mesh: trimesh's
    reading and messages; no decimated copy cached yet)."""
    from ..render.ply_arrays import read_plain_ply

    mesh = read_plain_ply(path)
    if mesh is None or mesh.faces.max() >= len(mesh.vertices) or mesh.faces.min() < 0:
        return None
    if not _used_finite(mesh.vertices, mesh.faces):
        return None
    if max_faces <= 0 or len(mesh.faces) <= max_faces:
        return mesh, path, len(mesh.faces)
    cached = read_plain_ply(ws.occluder_path(path, max_faces))
    if cached is None or not 0 < len(cached.faces) <= max_faces or cached.faces.max() >= len(cached.vertices):
        return None
    return cached, path, len(mesh.faces)
