"""The texture stage's per-view work: each view's depth test of every face and the faces' colours in its photo,
in this process or as one executor task per view over workspace files (WORKSPACE/mesh/texture_views/<view>.npz).

A view's column of the (F, L) tables depends on that view, its photo and the mesh only
(`view_selection.view_face_areas`, `view_face_colours`), so columns computed apart and stacked equal the ones of
one loop bit for bit, wherever they ran. The file of a view is kept when its key (mesh, photos, options)
matches: a stage interrupted half-way resubmits only the views not written. The files go once the stage is done.
"""

from __future__ import annotations

import functools
import shutil
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..atomic import atomic_path
from ..dense.depth import load_image, undistorted_views
from ..dense.views import DenseView
from ..errors import StageFailed
from ..workspace import Workspace, digest
from .texture_config import TextureConfig
from .view_selection import face_geometry, view_face_areas, view_face_colours

if TYPE_CHECKING:
    from ..executors import Executor


@dataclass(frozen=True)
class ViewTests:
    """Per face (F) and view (L): visible, inside (F, L) float32 projected areas (see
    `view_selection.face_view_areas`); colours (F, L, 3) float32 RGB of the face in the view where visible,
    else 0 (for the consistency check; None when it is off)."""

    visible: np.ndarray
    inside: np.ndarray
    colours: np.ndarray | None


def one_view(
    vertices: np.ndarray,
    faces: np.ndarray,
    normal: np.ndarray,
    centroid: np.ndarray,
    view: DenseView,
    image: np.ndarray | None,
    cfg: TextureConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(visible (F,), inside (F,), colours (F, 3) or None) of one view; image : (h, w, 3) uint8 RGB, needed
    when cfg.consistency_threshold > 0."""
    visible, inside = view_face_areas(
        vertices, faces, normal, centroid, view, cfg.depth_tolerance, cfg.min_cos, cfg.visibility_size
    )
    colours = view_face_colours(centroid, visible, view, image) if cfg.consistency_threshold > 0 else None
    return visible, inside, colours


def view_tests_here(
    vertices: np.ndarray,
    faces: np.ndarray,
    views: list[DenseView],
    images: list[np.ndarray],
    cfg: TextureConfig,
    threads: int = 1,
) -> ViewTests:
    """All views' tests in this process, on `threads` threads (the rasterisers release the GIL).
    vertices : (N, 3) float64 world; faces : (F, 3) int."""
    faces = np.ascontiguousarray(faces, np.int64)
    normal, centroid = face_geometry(vertices, faces)

    def one(i: int):
        return one_view(vertices, faces, normal, centroid, views[i], images[i], cfg)

    if threads > 1 and len(views) > 1:
        with ThreadPoolExecutor(threads) as pool:
            cols = list(pool.map(one, range(len(views))))
    else:
        cols = [one(i) for i in range(len(views))]
    return _stack(cols, len(faces))


def _stack(cols: list, F: int) -> ViewTests:
    visible = np.zeros((F, len(cols)), np.float32)
    inside = np.zeros_like(visible)
    colours = None if not cols or cols[0][2] is None else np.zeros((F, len(cols), 3), np.float32)
    for li, (vis, ins, col) in enumerate(cols):
        visible[:, li], inside[:, li] = vis, ins
        if colours is not None:
            colours[:, li] = col
    return ViewTests(visible, inside, colours)


# ---- one task per view over workspace files --------------------------------------------------------

TEST_FIELDS = ("depth_tolerance", "min_cos", "visibility_size", "consistency_threshold")


def views_dir(ws: Workspace) -> Path:
    """Folder of the per-view files while the texture stage runs."""
    return ws.mesh_dir / "texture_views"


def view_path(ws: Workspace, name: str) -> Path:
    return views_dir(ws) / (Path(name).stem + ".npz")


def view_key(cfg: TextureConfig, size: int, inputs: dict) -> str:
    """Identity of a per-view file: the options the tests use, the view size, the stage's inputs."""
    return digest(
        {
            "config": {
                k: getattr(cfg, k) > 0 if k == "consistency_threshold" else getattr(cfg, k) for k in TEST_FIELDS
            },
            "size": size,
            "inputs": inputs,
        }
    )


@functools.lru_cache(maxsize=2)
def _mesh_cached(path: str, mtime_ns: int) -> tuple[np.ndarray, ...]:
    import trimesh

    m = trimesh.load(path, process=False)
    vertices = np.asarray(m.vertices, np.float64)
    faces = np.ascontiguousarray(m.faces, np.int64)
    return (vertices, faces) + face_geometry(vertices, faces)


def _view_task(name: str, root: str, mesh_path: str, size: int, cfg: TextureConfig, key: str) -> dict:
    """One view's tests, written to view_path(ws, name), for an executor's worker (which reads the mesh, the
    undistorted model and the photo from the workspace at `root` itself)."""
    ws = Workspace(root)
    vertices, faces, normal, centroid = _mesh_cached(mesh_path, Path(mesh_path).stat().st_mtime_ns)
    view = undistorted_views(ws, size)[name]
    image = load_image(ws, view, grey=False) if cfg.consistency_threshold > 0 else None
    visible, inside, colours = one_view(vertices, faces, normal, centroid, view, image, cfg)
    idx = np.flatnonzero(inside > 0).astype(np.int32)  # visible > 0 only where inside > 0
    extra = {} if colours is None else {"colours": colours[idx]}
    path = view_path(ws, name)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, faces=idx, visible=visible[idx], inside=inside[idx], key=np.array(key), **extra)
    return {"view": name, "visible_faces": int((visible > 0).sum())}


def _read(path: Path, key: str | None = None) -> dict | None:
    """The arrays of a per-view file, or None when it is missing, unreadable or (with `key`) of another key."""
    try:
        with np.load(path) as z:
            if key is not None and str(z["key"]) != key:
                return None
            return {k: z[k] for k in z.files}
    except (OSError, KeyError, ValueError, EOFError):
        return None


def view_tests_on(
    ex: Executor,
    ws: Workspace,
    mesh_path: Path,
    F: int,
    views: list[DenseView],
    size: int,
    cfg: TextureConfig,
    key: str,
) -> tuple[ViewTests, int]:
    """All views' tests as one executor task per view not yet written with `key`; (tests, views computed)."""
    todo = [v.name for v in views if _read(view_path(ws, v.name), key) is None]
    ex.map(_view_task, todo, (str(ws.root), str(mesh_path), size, cfg, key), desc="texture views", workspace=ws.root)
    cols = []
    for v in views:
        z = _read(view_path(ws, v.name), key)
        if z is None:  # pragma: no cover - a worker's file vanished between its write and this read
            raise StageFailed(f"the texture view file of {v.name} is missing after its task finished")
        vis, ins = np.zeros(F, np.float32), np.zeros(F, np.float32)
        vis[z["faces"]], ins[z["faces"]] = z["visible"], z["inside"]
        col = None
        if "colours" in z:
            col = np.zeros((F, 3), np.float32)
            col[z["faces"]] = z["colours"]
        cols.append((vis, ins, col))
    return _stack(cols, F), len(todo)


def remove_view_files(ws: Workspace) -> None:
    """Drop the per-view files (the stage is done: its outputs hold the result)."""
    shutil.rmtree(views_dir(ws), ignore_errors=True)
