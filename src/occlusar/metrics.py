"""Metrics against ground truth: occlusion masks, scene meshes, camera poses and trajectories.

Every number occlusar claims is one of these, computed against a synthetic scene's truth or a
dataset's ground truth. Conventions: masks are (H, W) bool (or 0/255 uint8) arrays; poses are 4x4
`world_from_cam` matrices with OpenCV camera axes; meshes are `trimesh.Trimesh` in metres.
Trajectories sampled at other times are paired by `timestamps.associate`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping

import numpy as np

from .errors import InputError
from .geometry import rotation_error_deg, umeyama
from .timestamps import associate
from .view.raycast import MeshCaster

log = logging.getLogger(__name__)


# ---- masks --------------------------------------------------------------------------------------


def _as_bool(mask: np.ndarray) -> np.ndarray:
    m = np.asarray(mask)
    if m.ndim == 3:
        m = m[..., 0]
    return m > (127 if m.dtype == np.uint8 else 0)


def _check_pair(pred: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p, t = _as_bool(pred), _as_bool(true)
    if p.shape != t.shape:
        raise InputError(f"mask shapes differ: predicted {p.shape} vs true {t.shape}")
    return p, t


def _inter_union(pred: np.ndarray, true: np.ndarray) -> tuple[int, int]:
    return int(np.count_nonzero(pred & true)), int(np.count_nonzero(pred | true))


def mask_iou(pred: np.ndarray, true: np.ndarray) -> float:
    """Intersection over union of two masks (H, W) bool, or uint8 with 255 = set; 1.0 when both are empty."""
    i, u = _inter_union(*_check_pair(pred, true))
    return 1.0 if u == 0 else i / u


def pooled_iou(preds: Iterable[np.ndarray], trues: Iterable[np.ndarray]) -> float:
    """IoU pooled over frames: sum of intersections / sum of unions (empty frames weigh nothing)."""
    si = su = 0
    for p, t in zip(preds, trues, strict=True):
        i, u = _inter_union(*_check_pair(p, t))
        si, su = si + i, su + u
    return 1.0 if su == 0 else si / su


def mask_boundary(mask: np.ndarray, band_px: int = 3) -> np.ndarray:
    """Inner boundary band of a mask (H, W) bool: mask pixels within `band_px` of the background.

    The image border counts as background (as in Boundary IoU, Cheng et al. 2021).
    """
    import cv2

    m = _as_bool(mask).astype(np.uint8)
    k = np.ones((2 * band_px + 1, 2 * band_px + 1), np.uint8)
    padded = cv2.copyMakeBorder(m, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    eroded = cv2.erode(padded, k, borderType=cv2.BORDER_CONSTANT, borderValue=0)[1:-1, 1:-1]
    return (m > 0) & (eroded == 0)


def boundary_iou(pred, true, band_px: int = 3) -> float:
    """Boundary IoU: IoU of the masks' `band_px`-wide inner boundary bands.

    `pred`, `true`: one mask (H, W) each, or sequences of masks (pooled: sum of intersections /
    sum of unions over frames). 1.0 when every band is empty.
    """
    if isinstance(pred, np.ndarray) and pred.ndim == 2:  # one frame; a 3-D array is a stack (N, H, W)
        pred, true = [pred], [true]
    si = su = 0
    for p, t in zip(pred, true, strict=True):
        p, t = _check_pair(p, t)
        i, u = _inter_union(mask_boundary(p, band_px), mask_boundary(t, band_px))
        si, su = si + i, su + u
    return 1.0 if su == 0 else si / su


def flicker_counts(pred_prev, pred, true_prev, true) -> tuple[int, int]:
    """(false flips, stable pixels) of one pair of consecutive frames; masks (H, W) as in `mask_iou`.

    A false flip is a pixel whose predicted visibility changes between the two frames while the true
    one does not; the stable pixels are those where the truth does not change, counted inside the
    union of the four masks (elsewhere nothing is visible in either frame, so nothing can flip).
    """
    pp, p = _check_pair(pred_prev, pred)
    tp, t = _check_pair(true_prev, true)
    _check_pair(p, t)
    steady = ~(tp ^ t)
    region = pp | p | tp | t
    return int(np.count_nonzero((pp ^ p) & steady)), int(np.count_nonzero(region & steady))


def flicker_rate(preds: Iterable[np.ndarray], trues: Iterable[np.ndarray]) -> float:
    """Temporal instability of visibility masks: the share of pixels whose predicted visibility flips
    between consecutive frames where the true visibility does not (as in Watson et al., CVPR 2023).

    Pooled over the consecutive pairs of the sequences (sum of false flips / sum of stable pixels,
    `flicker_counts`), so a long sequence of empty frames weighs nothing; 0.0 when no pair has a
    stable pixel. A prediction offset from the truth by a constant pixel shift also counts: as the
    camera moves, its edge crosses pixels where the true edge does not.
    """
    flips = steady = 0
    prev = None
    for p, t in zip(preds, trues, strict=True):
        if prev is not None:
            f, s = flicker_counts(prev[0], p, prev[1], t)
            flips, steady = flips + f, steady + s
        prev = (p, t)
    return 0.0 if steady == 0 else flips / steady


def edge_distance_of_errors(pred: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (px) from each wrong pixel to the true mask's edge; masks (H, W) as in `mask_iou`.

    Returns (shown (H, W) float32, hidden (H, W) float32): for a pixel shown where the truth hides it, the
    distance to the nearest truly visible pixel; for one hidden where the truth shows it, the distance to
    the nearest truly hidden pixel (the image border does not count); 0 at pixels that are right. A pixel
    next to the true edge has distance 1, so `1 <= d <= 2` are the first two pixel rows beside the edge:
    an edge drawn 1-2 px off. Farther errors are a whole region shown or hidden (a surface the mesh lacks).
    """
    import cv2

    p, t = _check_pair(pred, true)
    shown, hidden = p & ~t, t & ~p
    out = []
    for wrong, target in ((shown, t), (hidden, ~t)):
        if not wrong.any():
            out.append(np.zeros(p.shape, np.float32))
            continue
        if not target.any():  # no edge in the frame: every wrong pixel is far from it
            out.append(np.where(wrong, np.inf, 0).astype(np.float32))
            continue
        # distanceTransform gives each non-zero pixel its distance to the nearest zero pixel (the target)
        d = cv2.distanceTransform((~target).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        out.append(np.where(wrong, d, 0).astype(np.float32))
    return out[0], out[1]


def edge_error_split(pred: np.ndarray, true: np.ndarray, band_px: float = 2.0) -> dict:
    """Wrong pixels of one frame split by their distance to the true mask's edge (`edge_distance_of_errors`).

    Returns counts: shown_near / shown_far (shown where hidden, within `band_px` of the edge / farther) and
    hidden_near / hidden_far likewise. Where a surface is missing from the mesh, the far counts hold the
    strip of hidden object drawn over it; an occlusion edge that is only misplaced fills the near ones.
    """
    shown, hidden = edge_distance_of_errors(pred, true)
    out = {}
    for name, d in (("shown", shown), ("hidden", hidden)):
        wrong = d > 0
        out[f"{name}_near"] = int(np.count_nonzero(wrong & (d <= band_px)))
        out[f"{name}_far"] = int(np.count_nonzero(d > band_px))
    return out


# ---- meshes -------------------------------------------------------------------------------------


def _as_trimesh(mesh):
    import trimesh

    if isinstance(mesh, trimesh.Trimesh):
        return mesh
    if isinstance(mesh, trimesh.Scene):
        return mesh.to_geometry() if hasattr(mesh, "to_geometry") else mesh.dump(concatenate=True)
    if isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        return trimesh.Trimesh(np.asarray(mesh[0], float), np.asarray(mesh[1], int), process=False)
    raise InputError(f"expected a trimesh or (vertices, faces), got {type(mesh).__name__}")


def surface_distance(points: np.ndarray, mesh) -> np.ndarray:
    """Unsigned distance (N,) from points (N, 3) to the surface of a triangle mesh (`view.raycast.MeshCaster`)."""
    return MeshCaster(mesh.vertices, mesh.faces).distance(points)


def mesh_metrics(
    pred,
    true,
    thresholds=(0.01, 0.02, 0.05),
    n_samples: int = 100_000,
    seed: int = 0,
    true_points: np.ndarray | None = None,
) -> dict:
    """Accuracy, completeness and precision/recall/F-score of a reconstructed mesh against the true mesh.

    `pred`: trimesh.Trimesh (or Scene, or (vertices (V, 3), faces (F, 3))); `true`: trimesh.Trimesh; same
    frame and unit (metres). `n_samples` points are drawn uniformly (by area) on each surface.
    accuracy = median distance of pred samples to the true surface; completeness = median distance of
    true samples to the pred surface; precision@d / recall@d = fraction of pred / true samples within d.
    `true_points` (M, 3), if given, replaces the uniform true samples (e.g. only the truth the cameras saw,
    so completeness is not charged for surfaces no photo shows); precision still uses the whole true mesh.
    """
    import trimesh

    pred, true = _as_trimesh(pred), _as_trimesh(true)
    if len(pred.faces) == 0:
        raise InputError("predicted mesh has no faces")
    rng = np.random.default_rng(seed)
    sp, _ = trimesh.sample.sample_surface(pred, n_samples, seed=rng)
    st = (
        trimesh.sample.sample_surface(true, n_samples, seed=rng)[0]
        if true_points is None
        else np.asarray(true_points, float)
    )
    d_pt = surface_distance(np.asarray(sp), true)  # pred -> true: accuracy / precision
    d_tp = surface_distance(np.asarray(st), pred)  # true -> pred: completeness / recall
    out = {
        "accuracy_m": float(np.median(d_pt)),
        "completeness_m": float(np.median(d_tp)),
        "accuracy_mean_m": float(d_pt.mean()),
        "completeness_mean_m": float(d_tp.mean()),
        "n_samples": int(n_samples),
        "n_true_samples": int(len(st)),
        "pred_faces": int(len(pred.faces)),
    }
    for d in thresholds:
        p, r = float(np.mean(d_pt <= d)), float(np.mean(d_tp <= d))
        f = 0.0 if p + r == 0 else 2 * p * r / (p + r)
        key = f"{round(d * 100, 3):g}cm"
        out[f"precision@{key}"], out[f"recall@{key}"], out[f"fscore@{key}"] = p, r, f
    return out


def recall_by_group(dist: np.ndarray, groups: Mapping[str, np.ndarray], thresholds=(0.01, 0.02, 0.05)) -> dict:
    """Where completeness is lost: per group of true samples, its share, recall@d and median distance.

    dist : (N,) distance of each true sample to the reconstruction (`surface_distance`); groups : name ->
    (N,) bool mask (they may overlap). `lost_share@d` is the group's part of all samples farther than d,
    so the groups to fix first have the largest one.
    """
    dist = np.asarray(dist, float)
    out = {}
    for name, m in groups.items():
        m = np.asarray(m, bool)
        row = {
            "n": int(m.sum()),
            "share": round(float(m.mean()), 4) if len(m) else 0.0,
            "median_m": round(float(np.median(dist[m])), 4) if m.any() else None,
        }
        for d in thresholds:
            key = f"{round(d * 100, 3):g}cm"
            miss = dist > d
            row[f"recall@{key}"] = round(float(np.mean(~miss[m])), 4) if m.any() else None
            row[f"lost_share@{key}"] = round(float(np.sum(miss & m) / max(miss.sum(), 1)), 4)
        out[name] = row
    return out


# ---- poses --------------------------------------------------------------------------------------


def align_similarity(est_centers: np.ndarray, true_centers: np.ndarray, with_scale: bool = True):
    """Similarity (s, R, t) with true ≈ s R est + t, fitted on camera centres (N, 3), N >= 3."""
    est_centers, true_centers = np.asarray(est_centers, float), np.asarray(true_centers, float)
    if len(est_centers) < 3 or len(est_centers) != len(true_centers):
        raise InputError(f"need >= 3 matched camera centres to align, got {len(est_centers)}")
    return umeyama(est_centers, true_centers, with_scale=with_scale)


def align_world_from_cam(world_from_cam: np.ndarray, s: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """world_from_cam (4, 4) of an estimate expressed in the frame X' = s R X + t (rotation part stays orthonormal)."""
    out = np.eye(4)
    out[:3, :3] = R @ world_from_cam[:3, :3]
    out[:3, 3] = s * R @ world_from_cam[:3, 3] + t
    return out


def pose_errors(est: Mapping[str, np.ndarray], true: Mapping[str, np.ndarray], with_scale: bool = True) -> dict:
    """Camera errors of estimated world_from_cam (name -> 4x4) against the truth, after similarity alignment.

    The similarity is fitted on the centres of the names present in both. `scene_distance_m` is the median
    distance of the true camera centres from their centroid (the ring radius for a ring of photos,
    `scene_distance`); `median_center_error_rel` is the median centre error divided by it. Per-item
    errors are listed by name.
    """
    names = [n for n in true if n in est and np.all(np.isfinite(est[n]))]
    if len(names) < 3:
        raise InputError(f"only {len(names)} estimated cameras match the truth; need >= 3 to align")
    ce = np.array([est[n][:3, 3] for n in names])
    ct = np.array([true[n][:3, 3] for n in names])
    s, R, t = align_similarity(ce, ct, with_scale)
    rot, cen = [], []
    for n in names:
        a = align_world_from_cam(est[n], s, R, t)
        rot.append(rotation_error_deg(a[:3, :3], true[n][:3, :3]))
        cen.append(float(np.linalg.norm(a[:3, 3] - true[n][:3, 3])))
    rot, cen = np.array(rot), np.array(cen)
    scene_d = scene_distance(ct)
    return {
        "n_true": len(true),
        "n_matched": len(names),
        "median_rotation_error_deg": float(np.median(rot)),
        "max_rotation_error_deg": float(rot.max()),
        "median_center_error_m": float(np.median(cen)),
        "max_center_error_m": float(cen.max()),
        "scene_distance_m": scene_d,
        "median_center_error_rel": float(np.median(cen) / scene_d) if scene_d > 0 else float("nan"),
        "scale": float(s),
        "per_item": {
            n: {"rotation_error_deg": float(r), "center_error_m": float(c)} for n, r, c in zip(names, rot, cen)
        },
    }


def scene_distance(true_centers: np.ndarray) -> float:
    """The length relative camera errors are divided by: the median distance of the true camera centres
    (N, 3) from their centroid."""
    c = np.asarray(true_centers, float)
    return float(np.median(np.linalg.norm(c - c.mean(0), axis=1)))


def ate_rmse(est: np.ndarray, true: np.ndarray, with_scale: bool = False) -> float:
    """TUM absolute trajectory error: RMSE (m) of translations after aligning est to true (rigid by default).

    `est`, `true`: (N, 4, 4) world_from_cam of the same frames; frames where either is not finite (no pose)
    are left out of the alignment and the RMSE.
    """
    return ate(est, true, with_scale)["rmse_m"]


def ate(est: np.ndarray, true: np.ndarray, with_scale: bool = False) -> dict:
    """ATE details: rmse_m, median_m, max_m, per-frame errors (N,) (NaN where a frame has no pose), n_used."""
    est, true = np.asarray(est, float), np.asarray(true, float)
    if est.shape != true.shape or est.ndim != 3:
        raise InputError(f"trajectories differ in shape: {est.shape} vs {true.shape}")
    ok = np.all(np.isfinite(est.reshape(len(est), -1)), 1) & np.all(np.isfinite(true.reshape(len(true), -1)), 1)
    if ok.sum() < 3:
        raise InputError(f"only {int(ok.sum())} frames have poses in both trajectories; need >= 3")
    s, R, t = umeyama(est[ok, :3, 3], true[ok, :3, 3], with_scale=with_scale)
    aligned = (s * est[:, :3, 3] @ R.T) + t
    err = np.full(len(est), np.nan)
    err[ok] = np.linalg.norm(aligned[ok] - true[ok, :3, 3], axis=1)
    e = err[ok]
    return {
        "rmse_m": float(np.sqrt(np.mean(e**2))),
        "median_m": float(np.median(e)),
        "max_m": float(e.max()),
        "n_used": int(ok.sum()),
        "n_frames": int(len(est)),
        "scale": float(s),
        "per_frame_m": err,
    }


def ate_by_time(
    times_est: np.ndarray,
    est: np.ndarray,
    times_true: np.ndarray,
    true: np.ndarray,
    max_dt: float = 0.02,
    with_scale: bool = False,
) -> dict:
    """ATE of a trajectory against ground truth sampled at other times (TUM's evaluate_ate.py).

    times_* : (N,) / (M,) s; est, true : (N, 4, 4) / (M, 4, 4) world_from_cam (NaN = no pose). Frames are
    paired one-to-one by `associate`; then `ate` on the pairs. Adds matched (pairs), index_est /
    index_true (M',) int (the pairs), path_length_m (of the matched true centres).
    """
    pairs = associate(times_est, times_true, max_dt)
    if len(pairs) < 3:
        raise InputError(f"only {len(pairs)} frames match the ground truth within {max_dt} s; need >= 3")
    ie, it = (np.array(v, int) for v in zip(*pairs))
    est, true = np.asarray(est, float)[ie], np.asarray(true, float)[it]
    out = ate(est, true, with_scale)
    path = true[:, :3, 3][np.all(np.isfinite(true[:, :3, 3]), axis=1)]
    out.update(
        matched=len(pairs),
        index_est=ie,
        index_true=it,
        path_length_m=float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()),
    )
    return out
