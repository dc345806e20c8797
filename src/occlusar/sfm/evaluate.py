"""Camera poses of an SfM model against ground truth, after a similarity alignment of camera centres."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry import apply_similarity_to_cam_from_world, camera_center, invert, rotation_error_deg, se3, umeyama
from .model import SparseModel


def evaluate_against_truth(model: SparseModel, truth_world_from_cam: dict[str, np.ndarray]) -> dict:
    """Registration and pose errors of `model` against true poses keyed by image name.

    truth_world_from_cam : {name: (4, 4) world_from_cam, OpenCV axes}. The model's camera centres are
    aligned to the true ones with a similarity (Umeyama), then each registered camera is compared.
    Returns num_truth, num_registered (of the truth's images), missing (names), and, with >= 3
    registered: rotation_deg / centre_err (median, max; centre errors in truth units and relative to
    the spread of the true centres, i.e. their RMS distance from their centroid), scale, per_image.
    """
    est = {im.name: im.cam_from_world for im in model.images.values() if im.name in truth_world_from_cam}
    names = sorted(est)
    out = {"num_truth": len(truth_world_from_cam), "num_registered": len(names),
           "missing": sorted(set(truth_world_from_cam) - set(est))}
    if len(names) < 3:
        return out
    c_est = np.array([camera_center(est[n]) for n in names])
    c_true = np.array([truth_world_from_cam[n][:3, 3] for n in names])
    s, R, t = umeyama(c_est, c_true)
    spread = float(np.sqrt(((c_true - c_true.mean(0)) ** 2).sum(1).mean()))
    per_image = {}
    for n, ce, ct in zip(names, c_est, c_true):
        aligned = apply_similarity_to_cam_from_world(est[n], s, R, t)
        true_cfw = invert(truth_world_from_cam[n])
        per_image[n] = {"rotation_deg": rotation_error_deg(aligned[:3, :3], true_cfw[:3, :3]),
                        "centre_err": float(np.linalg.norm(s * R @ ce + t - ct))}
    rot = np.array([v["rotation_deg"] for v in per_image.values()])
    cen = np.array([v["centre_err"] for v in per_image.values()])
    out.update(rotation_deg_median=float(np.median(rot)), rotation_deg_max=float(rot.max()),
               centre_err_median=float(np.median(cen)), centre_err_max=float(cen.max()),
               centre_err_rel_median=float(np.median(cen) / spread), scale=s, per_image=per_image)
    return out


def read_middlebury_par(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Middlebury `*_par.txt` ("name k11..k33 r11..r33 t1 t2 t3", projection K [R|t], world -> camera).

    Returns ({name: (4, 4) world_from_cam}, {name: (3, 3) K}).
    """
    path = Path(path)
    lines = path.read_text().split("\n")
    try:
        n = int(lines[0])
        rows = [ln.split() for ln in lines[1:1 + n]]
        world_from_cam, K = {}, {}
        for r in rows:
            v = np.array(r[1:], float)
            K[r[0]] = v[:9].reshape(3, 3)
            world_from_cam[r[0]] = invert(se3(v[9:18].reshape(3, 3), v[18:21]))
    except (ValueError, IndexError) as e:
        raise InputError(f"{path} is not a Middlebury camera file ({e})") from e
    return world_from_cam, K
