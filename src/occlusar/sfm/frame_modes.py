"""The alignment stage's estimated frames: `auto` (upright, marker scale) and `gcp` (ground control).

Glue between the workspace (working photos, the image list) and the pure estimators of
sfm/scene_frame.py, sfm/markers.py and sfm/gcp.py. Each returns scene_from_sfm (4, 4) and the stats the
manifest keeps.
"""

from __future__ import annotations

import json
import logging

import numpy as np

from ..errors import StageFailed
from ..geometry import umeyama
from ..workspace import Workspace
from . import colmap_adapter as colmap
from .gcp import fit_ground_control, read_measures, read_points, working_pixels
from .gcp_bundle import adjust_with_control, leave_one_out
from .markers import detect_in_images, scale_from_markers, triangulate_markers
from .model import SparseModel
from .scene_frame import SPREAD_WARN_DEG, estimate_scene_frame, up_from_cameras

log = logging.getLogger(__name__)

MAX_POINT_ERROR_PX = 2.0
MARKER_FLAT_DEG = 10.0
"""A marker whose normal is within this of up lies on a horizontal surface."""
LEAVE_ONE_OUT_MAX_POINTS = 20
LEAVE_ONE_OUT_MAX_PHOTOS = 50
"""Ground control: up to these many points and photos, each point is also left out of its own adjustment
(one more bundle adjustment per point) to report its held-out residual (gcp_loo_residuals): the in-fit
residuals are fitted. On the 4-photo MicMac wall the 6 extra adjustments take 1.0 CPU s (one: 0.17 s)."""


def auto_frame(
    model: SparseModel, ws: Workspace, marker_size: float = 0.0, marker_dict: str = "4x4_50"
) -> tuple[np.ndarray, str, dict]:
    """(scene_from_sfm, source, stats) of the upright frame; source "marker" when a marker gave the scale."""
    names = sorted(im.name for im in model.images.values())
    cfw = np.array([model.image_by_name(n).cam_from_world for n in names])
    good = np.asarray(model.points_error, float) <= MAX_POINT_ERROR_PX
    points = model.points_xyz[good] if good.sum() >= 30 else model.points_xyz
    scale, floor_point, stats, source = 1.0, None, {}, "auto"
    if marker_size > 0:
        marker = _marker_scale(model, ws, names, marker_size, marker_dict, cfw)
        if marker is not None:
            scale, floor_point, mstats = marker
            stats.update(mstats)
            source = "marker"
    frame = estimate_scene_frame(points, cfw, scale=scale, floor_point=floor_point)
    stats.update(frame.stats)
    stats["units"] = "metres" if source == "marker" else "reconstruction units"
    stats["scale_source"] = "marker" if source == "marker" else "none"
    if stats["up_spread_deg"] > SPREAD_WARN_DEG or stats["up_outlier_photos"]:
        sideways = stats["up_outlier_photos"]
        log.warning(
            "the photos disagree about up: roll spread %.1f deg%s",
            stats["up_spread_deg"],
            f", {sideways} photo(s) held sideways left out" if sideways else "",
        )
    if source != "marker":
        log.info("no scale given or found: the scene frame is in reconstruction units")
    log.info(
        "scene frame: up from %s (photo spread %.2f deg), floor from %s (%d inliers), x/y from %s, units %s",
        stats["up_source"],
        stats["up_spread_deg"],
        stats["floor_source"],
        stats["floor_inliers"],
        stats["wall_source"],
        stats["units"],
    )
    return frame.scene_from_sfm, source, stats


def _marker_scale(model, ws, names, size, dictionary, cfw):
    import cv2

    images = {}
    for n in names:
        img = cv2.imread(str(ws.images_dir / n), cv2.IMREAD_GRAYSCALE)
        if img is not None:
            images[n] = img
    markers = triangulate_markers(detect_in_images(images, dictionary), model)
    ms = scale_from_markers(markers, size)
    if ms is None:
        log.warning(
            "no ArUco marker (%s) seen in 2 or more registered photos: the scene frame stays in reconstruction units",
            dictionary,
        )
        return None
    stats = {
        "marker_ids": list(ms.marker_ids),
        "marker_size_m": size,
        "markers": ms.per_marker,
        "marker_scale_spread": round(ms.spread, 5),
        "marker_reprojection_px": round(float(np.mean([m.reprojection_px for m in markers])), 4),
        "marker_squareness": round(float(np.mean([m.squareness for m in markers])), 5),
    }
    log.info(
        "scale from marker(s) %s: %.5g m per unit (corner reprojection %.2f px, squareness %.2f %%)",
        ", ".join(map(str, ms.marker_ids)),
        ms.scale,
        stats["marker_reprojection_px"],
        100 * stats["marker_squareness"],
    )
    if ms.spread > 0.02:
        log.warning(
            "markers %s disagree about the scale by %.1f %% (RMS): one may not be %.3g m",
            ", ".join(map(str, ms.marker_ids)),
            100 * ms.spread,
            size,
        )
    up = up_from_cameras(cfw).up
    centres = -np.einsum("nji,nj->ni", cfw[:, :3, :3], cfw[:, :3, 3])
    flat = [
        m
        for m in markers
        if np.degrees(np.arccos(np.clip(abs(m.normal @ up), 0, 1))) <= MARKER_FLAT_DEG
        and m.centre @ up < np.median(centres @ up)
    ]
    floor_point = None
    if flat:  # the lowest flat marker lies on the floor (or on a table: then the floor plane corrects nothing)
        floor_point = min(flat, key=lambda m: m.centre @ up).centre
        stats["floor_marker_id"] = min(flat, key=lambda m: m.centre @ up).marker_id
    return ms.scale, floor_point, stats


def gcp_inputs(
    ws: Workspace, points_path: str, measures_path: str
) -> tuple[dict[str, np.ndarray], dict[str, dict[str, np.ndarray]]]:
    """(points {name: (3,) ground frame}, measures {photo: {name: (2,) working-copy pixels, COLMAP convention}});
    measures of photos that were not imported are kept as given (reported later as not registered)."""
    points = read_points(points_path)
    measures = read_measures(measures_path)
    infos = {d["name"]: d for d in json.loads(ws.image_list_path.read_text())}
    working = {}
    for photo, m in measures.items():
        info = infos.get(photo)
        if info is None:
            working[photo] = m
            continue
        orientation = _exif_orientation(info["source"])
        names = sorted(m)
        uv = working_pixels(
            np.array([m[n] for n in names]),
            (info["source_width"], info["source_height"]),
            orientation,
            (info["width"], info["height"]),
        )
        working[photo] = dict(zip(names, uv))
    return points, working


def gcp_frame(model: SparseModel, ws: Workspace, points_path: str, measures_path: str) -> tuple[np.ndarray, dict]:
    """(scene_from_sfm, stats) of the ground frame given by control points (positions + pixel measures)."""
    points, working = gcp_inputs(ws, points_path, measures_path)
    fit = fit_ground_control(points, working, model)
    stats = {
        "units": "ground control units",
        "scale_source": "gcp",
        "gcp_used": list(fit.used),
        "gcp_rms": fit.rms,
        "gcp_residuals": fit.residuals,
        "gcp_reprojection_px": fit.reprojection_px,
        "gcp_views": fit.views,
    }
    log.info("ground control: %d points, RMS residual %.4g (ground units)", len(fit.used), fit.rms)
    return fit.scene_from_sfm, stats


def gcp_bundle(model_dir, ws: Workspace, points_path: str, measures_path: str, stats: dict) -> tuple[np.ndarray, dict]:
    """Adjust the model in `model_dir` (in the ground frame already, by `gcp_frame`) with its control points
    held at their positions (sfm/gcp_bundle.py), in place. Returns (adjusted_from_similarity, stats):
    (4, 4) the similarity that best maps the model's tie points as the control points' similarity put them
    onto where the adjustment moved them (it reshapes the model, so no similarity is exact), and `stats`
    with the adjusted figures: the residuals and RMS of the similarity alone move to
    gcp_similarity_residuals / gcp_similarity_rms."""
    points, working = gcp_inputs(ws, points_path, measures_path)
    used = stats["gcp_used"]
    model = colmap.read_model(model_dir)
    with colmap.colmap_log(ws.log_file("alignment")):
        # each point left out before the model is replaced: the adjustments without it start from the same
        # similarity-aligned model as the one with all points
        small = len(used) <= LEAVE_ONE_OUT_MAX_POINTS and len(model.images) <= LEAVE_ONE_OUT_MAX_PHOTOS
        loo = leave_one_out(model_dir, points, working, used) if small else {}
        fit = adjust_with_control(model_dir, model_dir, points, working, used)
    adjusted = colmap.read_model(model_dir)
    # the adjustment writes its solution back into the model as it was: the same point ids
    rows = adjusted.point_index()
    common = [i for i, pid in enumerate(model.point_ids) if int(pid) in rows]
    a = model.points_xyz[common]
    b = adjusted.points_xyz[[rows[int(model.point_ids[i])] for i in common]]
    s, R, t = umeyama(a, b)
    moved = np.linalg.norm(s * a @ R.T + t - b, axis=1)
    after = {im.name: im.center for im in adjusted.images.values()}
    centre_shift = max(float(np.linalg.norm(s * R @ im.center + t - after[im.name])) for im in model.images.values())
    adjusted_from_similarity = np.eye(4)
    adjusted_from_similarity[:3, :3] = s * R
    adjusted_from_similarity[:3, 3] = t
    if not fit.usable:
        raise StageFailed("the bundle adjustment with ground control points did not converge to a usable solution")
    cams = {
        str(cid): {
            "model": c["model"],
            "model_after": c["model_after"],
            "focal_px_before": c["params"][0],
            "focal_px_after": c["params_after"][0],
            "params_after": c["params_after"],
        }
        for cid, c in fit.cameras.items()
    }
    out = {
        **stats,
        "gcp_bundle": True,
        "gcp_similarity_rms": stats["gcp_rms"],
        "gcp_similarity_residuals": stats["gcp_residuals"],
        "gcp_rms": fit.rms,
        "gcp_residuals": fit.residuals,
        "gcp_reprojection_px": fit.reprojection_px,
        "gcp_cameras": cams,
        "gcp_bundle_reprojection_px": fit.mean_reprojection_error_px,
        # how far the adjusted model is from the best similarity of the mapped one (scene_from_sfm)
        "gcp_bundle_similarity_residual_median": float(np.median(moved)),
        "gcp_bundle_similarity_residual_max_centre": centre_shift,
    }
    if loo:
        out["gcp_loo_residuals"] = loo
        out["gcp_loo_rms"] = float(np.sqrt(np.mean(np.square(list(loo.values())))))
    log.info(
        "ground control in the bundle adjustment: RMS residual %.4g (similarity alone %.4g, each point left out %s); "
        "focal %s",
        fit.rms,
        stats["gcp_rms"],
        f"{out['gcp_loo_rms']:.4g}" if loo else "not computed",
        ", ".join(f"{c['focal_px_before']:.1f} -> {c['focal_px_after']:.1f} px" for c in cams.values()),
    )
    return adjusted_from_similarity, out


def _exif_orientation(path: str) -> int:
    from PIL import Image

    try:
        with Image.open(path) as im:
            return int(im.getexif().get(0x0112, 1))
    except (OSError, ValueError):
        return 1
