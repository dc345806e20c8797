"""Views of the dense workspace: scaled pinhole cameras, neighbour selection and depth ranges.

Pixel convention: `DenseView.K_opencv` is in OpenCV's (array index) form, the centre of the top-left
pixel at (0, 0), as OpenCV's warps and depth back-projection use it (`occlusar.camera`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..geometry import camera_center
from ..sfm.model import SparseModel

PREFERRED_ANGLE_DEG = 8.0


@dataclass(frozen=True)
class DenseView:
    """One registered, undistorted view at the working scale.

    K_opencv : (3, 3) float64, OpenCV's pixel convention; cam_from_world : (4, 4) float64; width, height : working size (px);
    scale : working size / undistorted image size.
    """

    name: str
    K_opencv: np.ndarray
    cam_from_world: np.ndarray
    width: int
    height: int
    scale: float

    @property
    def center(self) -> np.ndarray:
        return camera_center(self.cam_from_world)


def working_scale(width: int, height: int, max_image_size: int) -> float:
    """Factor from the undistorted image size to the working size (<= 1)."""
    if max_image_size <= 0 or max(width, height) <= max_image_size:
        return 1.0
    return max_image_size / max(width, height)


def dense_views(model: SparseModel, max_image_size: int) -> dict[str, DenseView]:
    """DenseView per registered image name of a PINHOLE (undistorted) model."""
    out = {}
    for im in model.images.values():
        cam = model.cameras[im.camera_id]
        s = working_scale(cam.width, cam.height, max_image_size)
        w, h = int(round(cam.width * s)), int(round(cam.height * s))
        K = Camera.from_K(cam.K).scaled_by(w / cam.width, h / cam.height).K_opencv
        out[im.name] = DenseView(im.name, K, np.asarray(im.cam_from_world, float), w, h, s)
    return out


def view_points(model: SparseModel) -> dict[str, np.ndarray]:
    """Row indices into model.points_xyz of the 3D points each image observes."""
    index = model.point_index()
    out = {}
    for im in model.images.values():
        ids = im.point3D_ids[im.point3D_ids >= 0]
        out[im.name] = np.unique(np.array([index[int(p)] for p in ids if int(p) in index], np.int64))
    return out


def select_neighbours(
    model: SparseModel,
    ref: str,
    k: int,
    min_angle_deg: float,
    max_angle_deg: float,
    seen: dict[str, np.ndarray] | None = None,
) -> list[str]:
    """The `k` best stereo partners of view `ref`, best first.

    Score (as COLMAP's and OpenMVS's view selection): over the SfM points both views see, the sum of a
    weight that peaks at a triangulation angle of PREFERRED_ANGLE_DEG and is 0 outside [min, max]. Small
    angles win over wide ones on purpose: on slanted surfaces (floors) wide pairs distort the matching
    window too much (floor coverage halves, docs/design-notes.md). Partners
    whose baseline points along the reference optical axis (forward motion) are skipped: they rectify badly.
    """
    seen = view_points(model) if seen is None else seen
    im_r = model.image_by_name(ref)
    c_r, z_r = im_r.center, im_r.cam_from_world[2, :3]
    scores = []
    for im in model.images.values():
        if im.name == ref:
            continue
        shared = np.intersect1d(seen[ref], seen[im.name], assume_unique=True)
        if len(shared) < 10:
            continue
        c = im.center
        base = c - c_r
        if np.linalg.norm(base) < 1e-12 or abs(np.dot(base / np.linalg.norm(base), z_r)) > 0.75:
            continue
        X = model.points_xyz[shared]
        a, b = X - c_r, X - c
        cosang = np.sum(a * b, 1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-12)
        ang = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
        w = np.minimum(ang / PREFERRED_ANGLE_DEG, (PREFERRED_ANGLE_DEG / np.maximum(ang, 1e-6)) ** 2)
        w[(ang < min_angle_deg) | (ang > max_angle_deg)] = 0
        scores.append((float(w.sum()), im.name))
    scores.sort(reverse=True)
    return [n for s, n in scores[:k] if s > 0]


def depth_range(model: SparseModel, ref: str, seen: dict[str, np.ndarray] | None = None) -> tuple[float, float]:
    """(near, far) depth of view `ref` from the SfM points it sees (robust percentiles, widened)."""
    seen = view_points(model) if seen is None else seen
    im = model.image_by_name(ref)
    X = model.points_xyz[seen[ref]] if len(seen[ref]) else model.points_xyz
    z = (X @ im.cam_from_world[:3, :3].T + im.cam_from_world[:3, 3])[:, 2]
    z = z[z > 0]
    if len(z) < 5:
        return 0.0, 0.0
    return float(np.percentile(z, 1) * 0.75), float(np.percentile(z, 99) * 1.3)
