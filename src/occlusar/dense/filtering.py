"""Stage `depth_filter`: keep the depths that agree with enough neighbouring views (geometric consistency).

A reference depth is back-projected to the world, projected into each checked view and compared with that
view's own depth there; it is kept when at least `min_consistent_views` views agree within the relative
tolerance, and (visibility) when fewer than `free_space_views` checked views see through it: their depth
there is clearly farther, so the point sits in space they see as empty. The kept depth is the mean of the
agreeing reprojected depths and its own (less noise).
Output: ws.filtered_depth_path(name), same npz layout as the depth stage; confidence = agreeing / checked.
"""

from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numba
import numpy as np

from ..errors import InputError, StageFailed
from ..executors import Executor
from ..workspace import Workspace, digest
from .config import DenseConfig
from .depth import _has_key, load_depth, load_scene, load_views, save_depth, task_stats, timed
from .previews import write_preview
from .views import DenseView, select_neighbours

log = logging.getLogger(__name__)

STAGE = "depth_filter"
UPSTREAM = ("depth",)


def backproject(depth: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) of the known pixels of depth (H, W) (0/NaN unknown), and their flat indices (N,)."""
    h, w = depth.shape
    idx = np.flatnonzero(depth.ravel() > 0)
    v, u = np.divmod(idx, w)
    z = depth.ravel()[idx].astype(np.float64)
    Xc = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], 1)
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    return (Xc - t) @ R, idx


FREE_SPACE_RADIUS = 2
"""Pixels around a projection that must all be known and farther for a view to see through a point: the
depth stage leaves 2 px unknown at depth edges, and a point of an object's real edge may land that far
off it in another view (pose and depth noise)."""


def _nearest_around(d: np.ndarray, radius: int = FREE_SPACE_RADIUS) -> np.ndarray:
    """(H, W) float32: the nearest depth within `radius` px of each pixel, 0 where any of them is unknown."""
    known = np.where(d > 0, d, 0).astype(np.float32)
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    return cv2.erode(known, k, borderType=cv2.BORDER_CONSTANT, borderValue=0)


def consistency(
    depth: np.ndarray,
    view: DenseView,
    others: list[tuple[DenseView, np.ndarray]],
    tol: float,
    free_space_margin: float = 0.0,
):
    """Agreement of a depth map with other views' depth maps.

    Returns (count (H, W) int32, depth_sum (H, W) float64, through (H, W) int32): per pixel, how many other
    views agree, the sum of the agreeing views' depths expressed along this view's ray (for averaging), and
    how many views see through the point: with `free_space_margin` > 0, a view whose depth at the point's
    projection, and everywhere within FREE_SPACE_RADIUS px of it, is known and farther than the point's own
    depth in that view by more than the margin (relative) sees empty space where the point is (0 when the
    margin is 0). Unknown depth is no evidence: a view with a gap there does not see through.
    """
    h, w = depth.shape
    if not others:
        return np.zeros((h, w), np.int32), np.zeros((h, w), np.float64), np.zeros((h, w), np.int32)
    hm = max(d.shape[0] for _, d in others)
    wm = max(d.shape[1] for _, d in others)
    D = np.zeros((len(others), hm, wm), np.float32)
    Dnear = np.zeros((len(others), hm, wm), np.float32)
    for i, (_, d) in enumerate(others):
        D[i, : d.shape[0], : d.shape[1]] = d
        if free_space_margin > 0:
            Dnear[i, : d.shape[0], : d.shape[1]] = _nearest_around(d)
    Ks = np.stack([ov.K_opencv for ov, _ in others]).astype(np.float64)
    Ts = np.stack([ov.cam_from_world for ov, _ in others]).astype(np.float64)
    sizes = np.array([[d.shape[1], d.shape[0]] for _, d in others], np.int64)
    world_from_ref = np.linalg.inv(view.cam_from_world)
    margin = float(free_space_margin) if free_space_margin > 0 else np.inf
    return _consistency_kernel(
        np.ascontiguousarray(depth, np.float32),
        view.K_opencv.astype(np.float64),
        world_from_ref,
        D,
        Dnear,
        Ks,
        Ts,
        sizes,
        float(tol),
        margin,
    )


@numba.njit(cache=True)  # no parallel=True: numba's OpenMP layer next to Open3D's crashed Poisson (SIGSEGV)
def _consistency_kernel(depth, K, world_from_ref, D, Dnear, Ks, Ts, sizes, tol, margin):  # pragma: no cover - compiled
    h, w = depth.shape
    count = np.zeros((h, w), np.int32)
    through = np.zeros((h, w), np.int32)
    dsum = np.zeros((h, w), np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    for v in range(h):
        for u in range(w):
            z = depth[v, u]
            if not (z > 0):
                continue
            xc, yc = (u - cx) / fx * z, (v - cy) / fy * z
            X = world_from_ref[0, 0] * xc + world_from_ref[0, 1] * yc + world_from_ref[0, 2] * z + world_from_ref[0, 3]
            Y = world_from_ref[1, 0] * xc + world_from_ref[1, 1] * yc + world_from_ref[1, 2] * z + world_from_ref[1, 3]
            Z = world_from_ref[2, 0] * xc + world_from_ref[2, 1] * yc + world_from_ref[2, 2] * z + world_from_ref[2, 3]
            for i in range(D.shape[0]):
                T = Ts[i]
                xo = T[0, 0] * X + T[0, 1] * Y + T[0, 2] * Z + T[0, 3]
                yo = T[1, 0] * X + T[1, 1] * Y + T[1, 2] * Z + T[1, 3]
                zo = T[2, 0] * X + T[2, 1] * Y + T[2, 2] * Z + T[2, 3]
                if zo <= 0:
                    continue
                uo = int(np.rint(Ks[i, 0, 0] * xo / zo + Ks[i, 0, 2]))
                vo = int(np.rint(Ks[i, 1, 1] * yo / zo + Ks[i, 1, 2]))
                if uo < 0 or vo < 0 or uo >= sizes[i, 0] or vo >= sizes[i, 1]:
                    continue
                do = D[i, vo, uo]
                if do > 0 and abs(do - zo) <= tol * zo:
                    count[v, u] += 1
                    dsum[v, u] += z * do / zo  # the other view's depth, along our ray
                elif do > 0 and Dnear[i, vo, uo] > zo * (1 + margin):
                    through[v, u] += 1
    return count, dsum, through


def filter_depth(
    depth: np.ndarray,
    view: DenseView,
    others: list[tuple[DenseView, np.ndarray]],
    tol: float,
    min_views: int,
    free_space_margin: float = 0.0,
    free_space_views: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """(filtered depth (H, W) float32, NaN = dropped; confidence (H, W) float32 = agreeing / checked views).

    A depth is kept when at least `min_views` other views agree with it and, with `free_space_margin` > 0,
    fewer than `free_space_views` views see through it (`consistency`): block matching puts points in
    front of an object's edge (the nearer surface spread over the farther one) that the views beside it
    agree with, while views from another side look past the edge and see the floor or wall behind them.
    """
    count, dsum, through = consistency(depth, view, others, tol, free_space_margin)
    keep = (depth > 0) & (count >= min_views)
    if free_space_margin > 0:
        keep &= through < free_space_views
    out = np.full(depth.shape, np.nan, np.float32)
    out[keep] = ((depth[keep] + dsum[keep]) / (count[keep] + 1)).astype(np.float32)
    conf = np.where(keep, count / max(len(others), 1), 0).astype(np.float32)
    return out, conf


@dataclass(frozen=True)
class FilterResult:
    """Filtered depth files by view name; mean fraction of pixels kept; skipped when already done."""

    depth_paths: dict[str, Path]
    kept_fraction: float
    skipped: bool


def filter_key(cfg: DenseConfig, upstream: str) -> str:
    """Identity of a filtered depth file (filter options and the depth stage it read); another key is redone."""
    return digest(
        {
            "filter": {
                k: getattr(cfg, k)
                for k in (
                    "filter_neighbours",
                    "pair_agreement",
                    "min_consistent_views",
                    "max_image_size",
                    "free_space_margin",
                    "free_space_views",
                )
            },
            "upstream": upstream,
        }
    )


def _filter_task(name: str, root: str, cfg: DenseConfig, raw_paths: dict[str, str], key: str) -> dict:
    """Filter one view against its neighbours' raw depth files; write its npz and preview; return stats."""
    with timed() as t:
        ws = Workspace(root)
        scene = load_scene(ws, cfg)
        nb = select_neighbours(scene.model, name, cfg.filter_neighbours, 1.0, 90.0, scene.seen)
        raw = load_depth(Path(raw_paths[name]), ("depth",))["depth"]
        others = [(scene.views[o], load_depth(Path(raw_paths[o]), ("depth",))["depth"]) for o in nb]
        d, c = filter_depth(
            raw,
            scene.views[name],
            others,
            cfg.pair_agreement,
            cfg.min_consistent_views,
            cfg.free_space_margin,
            cfg.free_space_views,
        )
        # the preview first: a view whose npz exists is complete (a killed run's rerun redoes the others)
        write_preview(ws.depth_previews_dir / (Path(name).stem + ".png"), d)
        save_depth(ws.filtered_depth_path(name), scene.views[name], d, c, key, raw_fraction=np.array((raw > 0).mean()))
    return {"kept": float(np.isfinite(d).mean()), "raw": float((raw > 0).mean())} | t


def _filtered_stats(path: Path) -> dict:
    z = load_depth(path, ("depth", "raw_fraction"))
    return {"kept": float((z["depth"] > 0).mean()), "raw": float(z["raw_fraction"])}


def run_depth_filter(
    ws: Workspace, cfg: DenseConfig, force: bool = False, executor: Executor | None = None
) -> FilterResult:
    """Filter every view's depth by geometric consistency; writes filtered npz files and PNG previews.

    One task per view (see occlusar.executors); views filtered before with the same key are kept.
    """
    with ws.run_stage(STAGE, cfg, upstream=UPSTREAM, force=force) as st:
        names = sorted(load_views(ws, cfg))
        paths = {n: ws.filtered_depth_path(n) for n in names}
        if st.skipped:
            return FilterResult(paths, float(st.record.stats.get("kept_fraction", 0)), True)
        up = st.upstream["depth"]
        raw_paths = ws.output("depth", "depth", "depth filtering")
        missing = sorted(set(names) - set(raw_paths))
        if missing:
            raise InputError(f"the depth stage recorded no depth map of {', '.join(missing)}; rerun it with --force")
        key = filter_key(cfg, up.fingerprint)
        previews = {n: ws.depth_previews_dir / (Path(n).stem + ".png") for n in names}
        todo = [n for n in names if force or not (_has_key(paths[n], key) and previews[n].exists())]
        with contextlib.ExitStack() as stack:
            ex = executor or stack.enter_context(Executor())
            stats = ex.map(
                _filter_task,
                todo,
                (str(ws.root), cfg, {n: str(p) for n, p in raw_paths.items()}, key),
                desc="depth filter",
                workspace=ws.root,
            )
        stats |= {n: _filtered_stats(paths[n]) for n in names if n not in stats}
        kept = [stats[n]["kept"] for n in names]
        if not any(k > 0 for k in kept):
            raise StageFailed("no depth survived the consistency filter (views disagree: poses or overlap too poor)")
        st.outputs = {"depth": paths, "previews": previews}
        st.stats = {
            "views": len(names),
            "computed": len(todo),
            "kept_fraction": round(float(np.mean(kept)), 4),
            "raw_fraction": round(float(np.mean([stats[n]["raw"] for n in names])), 4),
        } | task_stats(stats)
    return FilterResult(paths, st.stats["kept_fraction"], False)
