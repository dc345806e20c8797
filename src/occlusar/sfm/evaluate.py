"""Camera poses of an SfM model against ground truth, after a similarity alignment of camera centres."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry import invert, se3
from ..metrics import pose_errors
from .model import SparseModel


def evaluate_against_truth(model: SparseModel, truth_world_from_cam: dict[str, np.ndarray]) -> dict:
    """Registration and pose errors of `model` against true poses keyed by image name.

    truth_world_from_cam : {name: (4, 4) world_from_cam, OpenCV axes}. The errors are
    `occlusar.metrics.pose_errors` (similarity alignment of the camera centres; relative centre error
    = median centre error / median distance of the true cameras from their centroid). Returns
    num_truth, num_registered (of the truth's images), missing (names), and, with >= 3 registered:
    rotation_deg (median, mean, max) / centre_err (median, max; centre errors in truth units), centre_err_rel_median,
    scale, per_image.
    """
    est = {im.name: invert(im.cam_from_world) for im in model.images.values() if im.name in truth_world_from_cam}
    out = {
        "num_truth": len(truth_world_from_cam),
        "num_registered": len(est),
        "missing": sorted(set(truth_world_from_cam) - set(est)),
    }
    if len(est) < 3:
        return out
    e = pose_errors(est, truth_world_from_cam)
    out.update(
        rotation_deg_median=e["median_rotation_error_deg"],
        rotation_deg_max=e["max_rotation_error_deg"],
        rotation_deg_mean=float(np.mean([v["rotation_error_deg"] for v in e["per_item"].values()])),
        centre_err_median=e["median_center_error_m"],
        centre_err_max=e["max_center_error_m"],
        centre_err_rel_median=e["median_center_error_rel"],
        scale=e["scale"],
        per_image={
            n: {"rotation_deg": v["rotation_error_deg"], "centre_err": v["center_error_m"]}
            for n, v in sorted(e["per_item"].items())
        },
    )
    return out


def read_middlebury_par(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Middlebury `*_par.txt` ("name k11..k33 r11..r33 t1 t2 t3", projection K [R|t], world -> camera).

    Returns ({name: (4, 4) world_from_cam}, {name: (3, 3) K}).
    """
    path = Path(path)
    lines = path.read_text().split("\n")
    try:
        n = int(lines[0])
        rows = [ln.split() for ln in lines[1 : 1 + n]]
        world_from_cam, K = {}, {}
        for r in rows:
            v = np.array(r[1:], float)
            K[r[0]] = v[:9].reshape(3, 3)
            world_from_cam[r[0]] = invert(se3(v[9:18].reshape(3, 3), v[18:21]))
    except (ValueError, IndexError) as e:
        raise InputError(f"{path} is not a Middlebury camera file ({e})") from e
    return world_from_cam, K
