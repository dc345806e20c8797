"""`SparseModel`: a plain-numpy view of an SfM reconstruction, independent of pycolmap's classes.

Dense depth, tracking and the benchmarks read models through this, so a pycolmap release that renames
things changes only `colmap_adapter.py`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry import camera_center


@dataclass
class CameraModel:
    """A camera: COLMAP model name, image size and parameters (PINHOLE: fx, fy, cx, cy)."""

    camera_id: int
    model: str
    width: int
    height: int
    params: np.ndarray

    @property
    def K(self) -> np.ndarray:
        """3x3 calibration matrix (distortion, if any, ignored)."""
        p = self.params
        if self.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE"):
            f, cx, cy = p[0], p[1], p[2]
            return np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
        fx, fy, cx, cy = p[0], p[1], p[2], p[3]
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


@dataclass
class ImageModel:
    """A registered image: name, camera, pose and its 2D observations.

    keypoints : (M, 2) float64, pixel coordinates (COLMAP convention: centre of top-left pixel = 0.5)
    point3D_ids : (M,) int64, id of the observed 3D point or -1
    """

    image_id: int
    name: str
    camera_id: int
    cam_from_world: np.ndarray  # (4, 4)
    keypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    point3D_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    @property
    def center(self) -> np.ndarray:
        return camera_center(self.cam_from_world)


@dataclass
class SparseModel:
    """Cameras, registered images and 3D points (world frame) of one reconstruction.

    points_xyz : (P, 3) float64; points_rgb : (P, 3) uint8; points_error : (P,) px;
    point_ids : (P,) int64, the ids used in `ImageModel.point3D_ids`.
    """

    cameras: dict[int, CameraModel]
    images: dict[int, ImageModel]
    point_ids: np.ndarray
    points_xyz: np.ndarray
    points_rgb: np.ndarray
    points_error: np.ndarray

    def image_by_name(self, name: str) -> ImageModel:
        for im in self.images.values():
            if im.name == name:
                return im
        raise KeyError(name)

    def point_index(self) -> dict[int, int]:
        """Map from 3D point id to row in points_xyz."""
        return {int(p): i for i, p in enumerate(self.point_ids)}
