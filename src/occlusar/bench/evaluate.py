"""Score pipeline outputs against ground truth: SfM cameras, mesh, tracking, occlusion masks, RGB-D poses.

Every function takes paths or arrays of finished outputs and returns a JSON-able dict; frames are named
as in `occlusar.metrics` (world_from_cam 4x4, OpenCV camera axes).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry import invert, project, rotation_error_deg
from ..metrics import (
    align_similarity,
    align_world_from_cam,
    ate,
    ate_by_time,
    boundary_iou,
    flicker_rate,
    mask_iou,
    mesh_metrics,
    pooled_iou,
    pose_errors,
)
from ..poses_io import read_tum
from ..sfm.colmap_adapter import read_model
from ..view.raycast import MeshCaster

log = logging.getLogger(__name__)


def sfm_model_summary(sparse_dir: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """Registered images, points and mean reprojection error of a COLMAP model; plus {name: world_from_cam}."""
    model = read_model(sparse_dir)
    est = {im.name: invert(im.cam_from_world) for im in model.images.values()}
    err = np.asarray(model.points_error, float)
    return (
        {
            "registered": len(est),
            "points": int(len(model.points_xyz)),
            "mean_reprojection_error_px": float(err.mean()) if err.size else float("nan"),
        },
        est,
    )


def camera_errors(est: dict[str, np.ndarray], true: dict[str, np.ndarray]) -> tuple[dict, tuple | None]:
    """pose_errors of estimated cameras against the truth, and the similarity (s, R, t) true ≈ s R est + t."""
    names = [n for n in true if n in est]
    if len(names) < 3:
        return {"n_true": len(true), "n_matched": len(names), "error": "fewer than 3 registered"}, None
    sim = align_similarity(np.array([est[n][:3, 3] for n in names]), np.array([true[n][:3, 3] for n in names]))
    return pose_errors(est, true), sim


def transform_mesh(mesh, sim):
    """Copy of a trimesh mapped by X' = s R X + t."""
    s, R, t = sim
    m = mesh.copy()
    m.vertices = s * np.asarray(m.vertices) @ R.T + t
    return m


def visible_true_points(
    truth_mesh,
    cameras: list[tuple[np.ndarray, np.ndarray, int, int]],
    n: int = 100_000,
    min_views: int = 2,
    seed: int = 0,
) -> np.ndarray:
    """Uniform samples (<= n, 3) of the true surface seen by at least `min_views` cameras.

    cameras: [(K (3, 3) COLMAP pixel convention, cam_from_world (4, 4), width, height)]; a sample is seen
    when it projects inside the image in front of the camera and the ray-cast true depth there is within
    1 cm + 1 % of its own depth (not hidden).
    """
    import trimesh

    rng = np.random.default_rng(seed)
    pts = np.asarray(trimesh.sample.sample_surface(truth_mesh, 3 * n, seed=rng)[0])
    caster = MeshCaster(truth_mesh.vertices, truth_mesh.faces)
    views = np.zeros(len(pts), int)
    for K, cam_from_world, w, h in cameras:
        depth = caster.depth_image(K, cam_from_world, w, h)
        uv, z = project(K, cam_from_world, pts)
        c, r = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        ok = (z > 0) & (c >= 0) & (c < w) & (r >= 0) & (r < h)
        d = np.zeros(len(pts))
        d[ok] = depth[r[ok], c[ok]]
        views += ok & (np.abs(d - z) < 0.01 + 0.01 * z)
    seen = pts[views >= min_views]
    return seen[:n]


def mesh_vs_truth(
    mesh_path: Path, truth_mesh_path: Path, sim=None, n_samples: int = 100_000, cameras: list | None = None
) -> dict:
    """Accuracy / completeness / F-score of a mesh (optionally mapped into the truth frame by `sim`).

    With `cameras` (see `visible_true_points`), completeness and recall count only the truth seen by
    at least two of them; `visible_fraction` says how much of the true surface that is.
    """
    import trimesh

    pred = trimesh.load(mesh_path, force="mesh")
    if sim is not None:
        pred = transform_mesh(pred, sim)
    true = trimesh.load(truth_mesh_path, force="mesh")
    tp = visible_true_points(true, cameras, n_samples) if cameras else None
    out = mesh_metrics(pred, true, n_samples=n_samples, true_points=tp)
    if tp is not None:
        out["truth_restricted_to"] = "surface seen by >= 2 cameras"
    return out


def tracking_errors(est: np.ndarray, true: np.ndarray, sim=None) -> dict:
    """Per-frame tracking errors of est (N, 4, 4) world_from_cam (NaN = lost) against the truth (N, 4, 4).

    With `sim` (the photo cameras' similarity into the truth frame) the frames are compared in the truth
    frame without refitting; the TUM ATE (own similarity fit) is given as well.
    """
    n = min(len(est), len(true))
    est, true = est[:n], true[:n]
    lost = ~np.all(np.isfinite(est.reshape(n, -1)), 1)
    out = {"frames": int(n), "lost": int(lost.sum()), "lost_fraction": float(lost.mean()) if n else 0.0}
    rot = np.full(n, np.nan)
    cen = np.full(n, np.nan)
    if sim is not None:
        s, R, t = sim
        for i in np.nonzero(~lost)[0]:
            a = align_world_from_cam(est[i], s, R, t)
            rot[i] = rotation_error_deg(a[:3, :3], true[i][:3, :3])
            cen[i] = np.linalg.norm(a[:3, 3] - true[i][:3, 3])
        ok = ~lost
        aligned = np.full((n, 3), np.nan)
        for i in np.nonzero(ok)[0]:
            aligned[i] = align_world_from_cam(est[i], s, R, t)[:3, 3]
        out["est_xyz"] = [[None if not np.isfinite(v) else round(float(v), 4) for v in p] for p in aligned]
        out["true_xyz"] = np.round(true[:, :3, 3], 4).tolist()
        if ok.any():
            out.update(
                median_rotation_error_deg=float(np.median(rot[ok])),
                max_rotation_error_deg=float(rot[ok].max()),
                median_center_error_m=float(np.median(cen[ok])),
                max_center_error_m=float(cen[ok].max()),
            )
    if (~lost).sum() >= 3:
        a = ate(est, true, with_scale=True)
        out.update(ate_rmse_m=a["rmse_m"], ate_per_frame_m=_nan_list(a["per_frame_m"]))
    out["rotation_error_deg_per_frame"] = _nan_list(rot)
    out["center_error_m_per_frame"] = _nan_list(cen)
    return out


def _nan_list(a) -> list:
    return [None if not np.isfinite(v) else round(float(v), 6) for v in np.asarray(a, float)]


def _read_masks(folder: Path, n: int | None = None) -> list[np.ndarray]:
    import cv2

    files = sorted(Path(folder).glob("*.png"))[:n]
    return [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]


def occlusion_scores(pred_dir: Path, true_dir: Path, band_px: int = 3) -> dict:
    """Pooled IoU, pooled boundary IoU, flicker rate (`metrics.flicker_rate`) and per-frame IoU of predicted
    masks against the true masks (files in name order, frame i against frame i)."""
    pred, true = _read_masks(pred_dir), _read_masks(true_dir)
    n = min(len(pred), len(true))
    if n == 0:
        return {"error": f"no masks in {pred_dir}"}
    pred, true = pred[:n], true[:n]
    return {
        "frames": n,
        "pooled_iou": pooled_iou(pred, true),
        "boundary_iou": boundary_iou(pred, true, band_px),
        "flicker_rate": flicker_rate(pred, true),
        "iou_per_frame": [round(mask_iou(p, t), 4) for p, t in zip(pred, true)],
    }


def rgbd_trajectory_errors(traj_path: Path, gt_path: Path, max_dt: float = 0.02) -> tuple[dict, tuple | None]:
    """ATE (rigid, metric) of an RGB-D trajectory against TUM ground truth, frames associated by time stamp."""
    te, pe = read_tum(traj_path)
    tg, pg = read_tum(gt_path)
    try:
        a = ate_by_time(te, pe, tg, pg, max_dt, with_scale=False)
    except InputError as e:  # too few frames matched by time, or too few with a pose
        return {"error": str(e)}, None
    ie, ig = a["index_est"], a["index_true"]
    ok = np.isfinite(a["per_frame_m"])
    sim = _rigid_from_poses(pe[ie][ok], pg[ig][ok])
    lost = int((~np.all(np.isfinite(pe.reshape(len(pe), -1)), 1)).sum())
    return (
        {
            "frames": int(len(pe)),
            "matched_to_truth": int(a["matched"]),
            "lost": lost,
            "ate_rmse_m": a["rmse_m"],
            "ate_median_m": a["median_m"],
            "ate_max_m": a["max_m"],
            "ate_per_frame_m": _nan_list(a["per_frame_m"]),
            "est_xyz": np.round(pe[ie][:, :3, 3], 4).tolist(),
            "true_xyz": np.round(pg[ig][:, :3, 3], 4).tolist(),
        },
        sim,
    )


def _rigid_from_poses(est: np.ndarray, true: np.ndarray) -> tuple:
    """Rigid (1, R, t) with true ≈ R est + t from whole poses (N, 4, 4): R from the rotations (chordal mean
    of R_true R_est^T), t from the centres. Unlike a centre-only fit it is defined for a straight path."""
    M = sum(t[:3, :3] @ e[:3, :3].T for e, t in zip(est, true))
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    t = (true[:, :3, 3] - est[:, :3, 3] @ R.T).mean(0)
    return 1.0, R, t
