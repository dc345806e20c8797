"""Stage `depth`: one depth map per registered view, each an independent task over workspace files.

`estimate_view_depth(ws, name, cfg)` reads the undistorted model and images, matches the view against
its best partners (rectified semi-global matching, OpenCV StereoSGBM: SGM path aggregation, left-right
check, sub-pixel disparity), merges the pairs by consensus and writes ws.depth_path(name)
(npz: depth (H, W) float32 world units along the optical axis, 0 = unknown; confidence (H, W) float32 in
[0, 1]; normals (H, W, 3) float16, camera frame; K (3, 3) index convention; cam_from_world (4, 4); key).
A Dask/Ray map over the view names could call it as is; `run_depth` runs it for the views not done.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..atomic import atomic_path
from ..errors import InputError, StageFailed
from ..executors import Executor
from ..sfm import colmap_adapter
from ..sfm.model import SparseModel
from ..workspace import Workspace, config_dict, digest
from .config import DenseConfig
from .stereo import combine_pairs, pair_depth
from .views import DenseView, dense_views, depth_range, select_neighbours, view_points

log = logging.getLogger(__name__)

STAGE = "depth"
UPSTREAM = ("undistort",)


@dataclass(frozen=True)
class DenseScene:
    """What every depth task needs: the undistorted model, its views at the working scale, seen points."""

    model: SparseModel
    views: dict[str, DenseView]
    seen: dict[str, np.ndarray]


@functools.lru_cache(maxsize=4)
def _scene_cached(sparse_dir: str, mtime_ns: int, max_image_size: int) -> DenseScene:
    model = colmap_adapter.read_model(sparse_dir)
    return DenseScene(model, dense_views(model, max_image_size), view_points(model))


def load_scene(ws: Workspace, cfg: DenseConfig) -> DenseScene:
    """The dense scene of a workspace (cached per process)."""
    return _scene_cached(*_model_key(ws, cfg.max_image_size))


def load_views(ws: Workspace, cfg: DenseConfig) -> dict[str, DenseView]:
    """The dense views alone (cameras and poses, read in a tenth of load_scene's time; cached per process):
    what a stage's own process needs to name its tasks, which load the scene where they run."""
    return undistorted_views(ws, cfg.max_image_size)


def undistorted_views(ws: Workspace, max_image_size: int) -> dict[str, DenseView]:
    """The views of the undistorted model by name, longer side at most `max_image_size` (0: full size);
    cameras and poses only, cached per process (read-only)."""
    return _views_cached(*_model_key(ws, max_image_size))


def _model_key(ws: Workspace, max_image_size: int) -> tuple[str, int, int]:
    images_bin = ws.dense_sparse_dir / "images.bin"
    if not images_bin.exists():
        raise InputError(f"no undistorted model in {ws.dense_sparse_dir}: run the undistort stage first")
    return str(ws.dense_sparse_dir), images_bin.stat().st_mtime_ns, max_image_size


@functools.lru_cache(maxsize=4)
def _views_cached(sparse_dir: str, mtime_ns: int, max_image_size: int) -> dict[str, DenseView]:
    return dense_views(colmap_adapter.read_model(sparse_dir, points=False), max_image_size)


def load_image(ws: Workspace, view: DenseView, grey: bool = True) -> np.ndarray:
    """The undistorted image of a view at the working size: (H, W) uint8 grey or (H, W, 3) uint8 RGB."""
    return _read_image(ws.dense_images_dir / view.name, view.width, view.height, grey)


def _read_image(path: Path, width: int, height: int, grey: bool) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"cannot read undistorted image {path}")
    if img.shape[1] != width or img.shape[0] != height:
        img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)
    return img if grey else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def load_grey_cached(ws: Workspace, view: DenseView) -> np.ndarray:
    """load_image(ws, view) through a per-process cache, read-only: a photo is a partner of several views
    and a worker computes several of them, so each worker decodes it once (0.5 MB at 800 x 600)."""
    path = ws.dense_images_dir / view.name
    try:
        mtime = path.stat().st_mtime_ns
    except OSError:
        mtime = -1  # _read_image names the unreadable file
    return _grey_cached(str(path), mtime, view.width, view.height)


@functools.lru_cache(maxsize=32)
def _grey_cached(path: str, mtime_ns: int, width: int, height: int) -> np.ndarray:
    img = _read_image(Path(path), width, height, True)
    img.flags.writeable = False
    return img


def texture_mask(grey: np.ndarray, block: int, min_std: float) -> np.ndarray:
    """(H, W) bool: pixels whose block x block neighbourhood has grey-level std >= min_std."""
    g = grey.astype(np.float32)
    m = cv2.blur(g, (block, block))
    v = cv2.blur(g * g, (block, block)) - m * m
    return np.sqrt(np.maximum(v, 0)) >= min_std


FILTER_FIELDS = ("min_consistent_views", "filter_neighbours", "free_space_margin", "free_space_views")  # filter only


def view_key(cfg: DenseConfig, upstream: str) -> str:
    """Identity of a per-view depth file (the options depth estimation uses); another key is recomputed."""
    c = {k: v for k, v in config_dict(cfg).items() if k not in FILTER_FIELDS}
    if c.get("stereo_max_size") == 0:  # as every depth file was made before the option: those stay valid
        del c["stereo_max_size"]
    return digest({"config": c, "upstream": upstream})


def compute_view_depth(
    scene: DenseScene, name: str, cfg: DenseConfig, load
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Depth (H, W) float32 (NaN = unknown), confidence (H, W) float32 and the partners used, for view `name`.

    `load(view) -> (H, W) uint8` supplies grey images at the working scale; semi-global matching runs on
    the pairs resized to about `cfg.stereo_max_size` px (pair_depth's match_scale).
    """
    ref = scene.views[name]
    partners = select_neighbours(
        scene.model, name, cfg.num_neighbours + 2, cfg.min_angle_deg, cfg.max_angle_deg, scene.seen
    )
    near, far = depth_range(scene.model, name, scene.seen)
    img = load(ref)
    longest = max(ref.width, ref.height)
    match_scale = min(cfg.stereo_max_size / longest, 1.0) if cfg.stereo_max_size else 1.0
    depths, used = [], []
    if far > 0:
        for p in partners:
            if len(used) == cfg.num_neighbours:
                break
            src = scene.views[p]
            d = pair_depth(
                img,
                load(src),
                ref.K_opencv,
                ref.cam_from_world,
                src.K_opencv,
                src.cam_from_world,
                near,
                far,
                cfg.max_disparities,
                cfg.block_size,
                cfg.uniqueness,
                match_scale,
            )
            if d is not None:
                depths.append(d)
                used.append(p)
    if not depths:
        return np.full(img.shape, np.nan, np.float32), np.zeros(img.shape, np.float32), []
    depth, conf = combine_pairs(depths, cfg.pair_agreement, cfg.lone_pair)
    if cfg.min_texture_std > 0:
        depth[~texture_mask(img, cfg.texture_window, cfg.min_texture_std)] = np.nan
    depth[(depth < near) | (depth > far)] = np.nan
    if cfg.edge_erosion_px > 0:
        depth[near_side_of_jumps(depth, cfg.edge_erosion_px, cfg.edge_jump)] = np.nan
    conf[~np.isfinite(depth)] = 0
    return depth, conf, used


def near_side_of_jumps(depth: np.ndarray, radius: int, jump: float) -> np.ndarray:
    """(H, W) bool: known pixels with a farther known depth (by more than `jump`, relative) within `radius` px.

    Block matching spreads the nearer surface over the farther one at a depth edge (foreground fattening):
    the pixels just inside an occluding edge, and a whole side seen edge-on next to it, take the front
    surface's depth, which puts points in the air beside the object.
    """
    d = np.nan_to_num(depth, nan=0.0).astype(np.float32)
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    farthest = cv2.dilate(d, k)
    return (d > 0) & (farthest > d * (1 + jump))


def save_depth(path: Path, view: DenseView, depth: np.ndarray, confidence: np.ndarray, key: str, **extra) -> None:
    """Write one view's depth npz atomically (depth 0 = unknown; normals from the depth)."""
    from .normals import depth_normals  # numba: imported by the stages that write depth, not by their readers

    d = np.nan_to_num(depth, nan=0.0).astype(np.float32)
    arrays = {
        "depth": d,
        "confidence": confidence.astype(np.float32),
        "normals": depth_normals(d, view.K_opencv).astype(np.float16),
        "K": view.K_opencv,
        "cam_from_world": view.cam_from_world,
        "key": np.array(key),
        **extra,
    }
    with atomic_path(path) as tmp:
        write_npz(tmp, arrays)


NPZ_LEVEL = 1
"""zlib level of the depth files. NumPy's `savez_compressed` uses zlib's default, 6: level 1 compresses a
depth file's three maps in about 60 % of its CPU time, and the file is about 4 % larger."""


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """`np.savez_compressed(path, **arrays)` at zlib level `NPZ_LEVEL`: the same members ("NAME.npy"), read back
    by `np.load` as the same arrays."""
    import zipfile

    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=NPZ_LEVEL) as zf:
        for name, a in arrays.items():
            with zf.open(name + ".npy", "w", force_zip64=True) as out:
                np.lib.format.write_array(out, np.asanyarray(a), allow_pickle=False)


def load_depth(path: Path, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """The arrays of a depth npz (see module docstring), or only `keys` of them: each array is decompressed
    when it is read, and depth alone is a third of the work of depth + confidence + normals."""
    with np.load(path) as z:
        return {k: z[k] for k in (z.files if keys is None else keys)}


def _has_key(path: Path, key: str) -> bool:
    try:
        with np.load(path) as z:
            return str(z["key"]) == key
    except (OSError, KeyError, ValueError, EOFError):
        return False


def estimate_view_depth(ws: Workspace, view_name: str, cfg: DenseConfig, upstream: str = "") -> dict:
    """Compute and save the depth map of one registered view; returns per-view stats (valid_fraction: of
    the saved map's pixels with depth > 0, as `load_depth` would give it)."""
    scene = load_scene(ws, cfg)
    if view_name not in scene.views:
        raise InputError(f"{view_name} is not a registered view of {ws.dense_sparse_dir}")
    depth, conf, used = compute_view_depth(scene, view_name, cfg, lambda v: load_grey_cached(ws, v))
    save_depth(
        ws.depth_path(view_name), scene.views[view_name], depth, conf, view_key(cfg, upstream), partners=np.array(used)
    )
    return {"view": view_name, "partners": used, "valid_fraction": float((np.nan_to_num(depth, nan=0.0) > 0).mean())}


@dataclass(frozen=True)
class DepthResult:
    """Per-view depth files by view name, how many were computed now, mean valid fraction."""

    depth_paths: dict[str, Path]
    computed: int
    valid_fraction: float
    skipped: bool


def _depth_task(view_name: str, root: str, cfg: DenseConfig, upstream: str) -> dict:
    """One view's depth map, for an executor's worker (which opens the workspace at `root` itself)."""
    with timed() as t:
        out = estimate_view_depth(Workspace(root), view_name, cfg, upstream)
    return out | t


@contextlib.contextmanager
def timed():
    """Yields a dict that gets the block's wall and CPU seconds in this process ("task_s", "task_cpu_s")."""
    out: dict = {}
    w0, c0 = time.perf_counter(), time.process_time()
    try:
        yield out
    finally:
        out.update(task_s=time.perf_counter() - w0, task_cpu_s=time.process_time() - c0)


def task_stats(results: dict[str, dict]) -> dict:
    """Stage stats of the tasks run now: their total and longest wall seconds, total CPU seconds (the
    stage's wall time x workers against the total says how well the workers were kept busy)."""
    s = [r["task_s"] for r in results.values() if "task_s" in r]
    c = [r["task_cpu_s"] for r in results.values() if "task_cpu_s" in r]
    return {
        "task_s_total": round(sum(s), 2),
        "task_s_max": round(max(s, default=0.0), 2),
        "task_cpu_s_total": round(sum(c), 2),
    }


def run_depth(ws: Workspace, cfg: DenseConfig, force: bool = False, executor: Executor | None = None) -> DepthResult:
    """Depth maps of every registered view; views already done with this config are kept (resume).

    executor : where the views are computed (default: a local process pool, see occlusar.executors).
    """
    with ws.run_stage(STAGE, cfg, upstream=UPSTREAM, force=force) as st:
        views = load_views(ws, cfg)
        names = sorted(views)
        paths = {n: ws.depth_path(n) for n in names}
        if st.skipped:
            return DepthResult(paths, 0, float(st.record.stats.get("valid_fraction", 0)), True)
        up = st.upstream["undistort"]
        key = view_key(cfg, up.fingerprint)
        todo = [n for n in names if force or not _has_key(paths[n], key)]
        with contextlib.ExitStack() as stack:
            ex = executor or stack.enter_context(Executor())
            done = ex.map(_depth_task, todo, (str(ws.root), cfg, up.fingerprint), desc="depth maps", workspace=ws.root)
        # views computed now report their fraction; only those kept from an earlier run are read back
        fracs = [
            float(done[n]["valid_fraction"])
            if n in done
            else float((load_depth(paths[n], ("depth",))["depth"] > 0).mean())
            for n in names
        ]
        if not any(f > 0 for f in fracs):
            raise StageFailed("depth estimation found no depth in any view (too little overlap or texture?)")
        st.outputs = {"depth": dict(paths)}
        st.stats = {
            "views": len(names),
            "computed": len(todo),
            "valid_fraction": round(float(np.mean(fracs)), 4),
            "working_size": [views[names[0]].width, views[names[0]].height],
        } | task_stats(done)
    return DepthResult(paths, len(todo), st.stats["valid_fraction"], False)
