"""Ground-truth SfM workspaces from a synthetic scene (for tests and benchmarks of the dense stages).

Score meshes against the truth with `occlusar.metrics.mesh_metrics(pred, true, true_points=
observed_truth_samples(...))`.

`truth_workspace(scene_root, ws)` fills ws.images_dir with the photos and ws.sparse_dir with a COLMAP
model of the *true* cameras (PINHOLE) and 3D points sampled on the true surface, each observed by the
photos that see it (visibility by ray casting), so depth estimation can be measured without SfM error.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from ..geometry import invert
from ..sfm.colmap_adapter import write_model
from ..sfm.model import CameraModel, ImageModel, SparseModel
from ..view.raycast import MeshCaster
from ..workspace import Workspace
from .generate import read_truth


def visible_points(
    points: np.ndarray,
    caster: MeshCaster,
    K: np.ndarray,
    cam_from_world: np.ndarray,
    width: int,
    height: int,
    tol: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (M,) of points (N, 3) visible in a COLMAP-convention camera, and their pixels (M, 2).

    `caster` casts onto the surface that may hide them (`MeshCaster` of the true mesh)."""
    Xc = points @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (Xc[:, :2] / z[:, None]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    idx = np.flatnonzero(ok)
    c = invert(cam_from_world)[:3, 3]
    ray_d = points[idx] - c
    dist = np.linalg.norm(ray_d, axis=1)
    hit, _ = caster.cast(np.repeat(c[None], len(idx), 0), ray_d / dist[:, None])
    vis = hit >= dist * (1 - tol) - tol
    return idx[vis], uv[idx[vis]]


def truth_model(
    K: np.ndarray, size: tuple[int, int], photos_world_from_cam: dict, mesh, num_points: int = 4000, seed: int = 0
) -> SparseModel:
    """A SparseModel of the true cameras (one PINHOLE camera) and `num_points` true surface points."""
    import trimesh

    rng = np.random.default_rng(seed)
    pts, _ = trimesh.sample.sample_surface(mesh, num_points, seed=rng)
    pts = np.asarray(pts, float)
    w, h = size
    cam = CameraModel(1, "PINHOLE", w, h, np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]], float))
    images, seen_by = {}, np.zeros(len(pts), int)
    caster = MeshCaster.from_trimesh(mesh)
    for i, name in enumerate(sorted(photos_world_from_cam)):
        cfw = invert(np.asarray(photos_world_from_cam[name], float))
        idx, uv = visible_points(pts, caster, K, cfw, w, h)
        images[i + 1] = ImageModel(i + 1, name, 1, cfw, uv, idx.astype(np.int64))
        seen_by[idx] += 1
    return SparseModel(
        {1: cam},
        images,
        np.arange(len(pts), dtype=np.int64),
        pts,
        np.full((len(pts), 3), 128, np.uint8),
        np.zeros(len(pts)),
    )


def truth_workspace(scene_root: str | Path, ws: Workspace, num_points: int = 4000) -> SparseModel:
    """Fill ws.images_dir and ws.sparse_dir from a synthetic scene's photos and truth; returns the model."""
    import trimesh

    root = Path(scene_root)
    truth = read_truth(root)
    mesh = trimesh.load(truth.scene_ply, process=False)
    model = truth_model(truth.K_photos, truth.photo_size, truth.photos_world_from_cam, mesh, num_points)
    ws.images_dir.mkdir(parents=True, exist_ok=True)
    for name in truth.photos_world_from_cam:
        shutil.copy2(root / "photos" / name, ws.images_dir / name)
    write_model(model, ws.sparse_dir)
    return model


def observed_truth_samples(
    mesh,
    K: np.ndarray,
    size: tuple[int, int],
    photos_world_from_cam: dict,
    n_samples: int = 100_000,
    min_views: int = 2,
    seed: int = 0,
) -> np.ndarray:
    """Samples (M, 3) of the true surface that at least `min_views` photos see (what stereo can recover)."""
    import trimesh

    pts, _ = trimesh.sample.sample_surface(mesh, n_samples, seed=np.random.default_rng(seed))
    pts = np.asarray(pts, float)
    count = np.zeros(len(pts), int)
    caster = MeshCaster.from_trimesh(mesh)
    for w in photos_world_from_cam.values():
        idx, _ = visible_points(pts, caster, K, invert(np.asarray(w, float)), *size)
        count[idx] += 1
    return pts[count >= min_views]
