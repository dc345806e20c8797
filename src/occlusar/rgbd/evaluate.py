"""Trajectory evaluation: absolute trajectory error as TUM's evaluate_ate.py defines it."""

from __future__ import annotations

import numpy as np

from ..geometry import umeyama


def ate_rmse(times_est: np.ndarray, world_from_cam_est: np.ndarray, times_gt: np.ndarray,
             world_from_cam_gt: np.ndarray, max_dt: float = 0.02) -> dict:
    """ATE of camera centres after the rigid alignment (no scale) that minimises it.

    Estimated frames are matched to the ground-truth sample with the nearest timestamp (within `max_dt`);
    frames without a pose (NaN) are left out. Returns {"rmse", "mean", "median", "max", "matched", "path_length"}
    in metres.
    """
    te, Pe = np.asarray(times_est, float), np.asarray(world_from_cam_est, float)
    tg, Pg = np.asarray(times_gt, float), np.asarray(world_from_cam_gt, float)
    order = np.argsort(tg)
    tg, Pg = tg[order], Pg[order]
    idx = np.clip(np.searchsorted(tg, te), 1, len(tg) - 1)
    left_closer = np.abs(te - tg[idx - 1]) <= np.abs(tg[idx] - te)
    idx = np.where(left_closer, idx - 1, idx)
    ok = (np.abs(tg[idx] - te) <= max_dt) & np.all(np.isfinite(Pe[:, :3, 3]), axis=1) \
        & np.all(np.isfinite(Pg[idx, :3, 3]), axis=1)
    if ok.sum() < 3:
        raise ValueError(f"only {int(ok.sum())} frames match the ground truth within {max_dt} s")
    ce, cg = Pe[ok, :3, 3], Pg[idx[ok], :3, 3]
    _, R, t = umeyama(ce, cg, with_scale=False)
    err = np.linalg.norm(ce @ R.T + t - cg, axis=1)
    return {"rmse": float(np.sqrt(np.mean(err**2))), "mean": float(err.mean()), "median": float(np.median(err)),
            "max": float(err.max()), "matched": int(ok.sum()),
            "path_length": float(np.linalg.norm(np.diff(cg, axis=0), axis=1).sum())}
