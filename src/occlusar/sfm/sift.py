"""SIFT of the working photos with OpenCV, in the form COLMAP's database stores its own.

COLMAP's CPU SIFT (VLFeat) costs about 2.1 CPU-s per 1416 x 1064 photo on this machine, OpenCV's about 0.5 s
for the same detector (DoG on an upsampled first octave, 3 scales per octave, edge threshold 10, up to two
orientations a location): the mapper only needs the keypoints and descriptors, so either fills the database.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class SiftOptions:
    """OpenCV SIFT set up as COLMAP's extractor is."""

    max_num_features: int = 8192
    """Most keypoints kept (the strongest DoG responses)."""
    contrast_threshold: float = 0.02
    """OpenCV's threshold on the interpolated DoG peak x 3 scales an octave: 0.02 is COLMAP's peak threshold
    (0.02 / 3); OpenCV's own default (0.04) keeps about half as many weak corners."""
    edge_threshold: float = 10.0


_DETECTORS: dict = {}


def _detector(opts: SiftOptions):
    import cv2

    if opts not in _DETECTORS:
        # without precise upscaling the upsampled first octave puts keypoints (+0.25, +0.25) px off
        _DETECTORS[opts] = cv2.SIFT_create(
            nfeatures=opts.max_num_features,
            contrastThreshold=opts.contrast_threshold,
            edgeThreshold=opts.edge_threshold,
            enable_precise_upscale=True,
        )
    return _DETECTORS[opts]


def rootsift_u8(desc: np.ndarray) -> np.ndarray:
    """OpenCV SIFT descriptors (N, 128) float -> COLMAP's form: L1-normalised, square root, x512, uint8."""
    d = np.asarray(desc, np.float32)
    d = np.sqrt(d / np.maximum(d.sum(1, keepdims=True), 1e-12))
    return np.clip(np.round(512.0 * d), 0, 255).astype(np.uint8)


def detect(gray: np.ndarray, opts: SiftOptions = SiftOptions()) -> tuple[np.ndarray, np.ndarray]:
    """SIFT of one image.

    gray : (H, W) uint8.
    Returns keypoints (N, 4) float32 as COLMAP stores them (x, y in COLMAP's pixel convention, top-left pixel
    centre at 0.5; scale in pixels; orientation in radians) and descriptors (N, 128) uint8 RootSIFT.
    """
    kps, desc = _detector(opts).detectAndCompute(gray, None)
    if desc is None or not kps:
        return np.zeros((0, 4), np.float32), np.zeros((0, 128), np.uint8)
    kp = np.array([(k.pt[0] + 0.5, k.pt[1] + 0.5, k.size / 2.0, np.deg2rad(k.angle)) for k in kps], np.float32)
    return kp, rootsift_u8(desc)


def detect_file(path: str | Path, opts: SiftOptions = SiftOptions()) -> tuple[np.ndarray, np.ndarray]:
    """`detect` on a photo file read as grey; (0, 4) and (0, 128) arrays when it cannot be read."""
    import cv2

    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if gray is None:
        return np.zeros((0, 4), np.float32), np.zeros((0, 128), np.uint8)
    return detect(gray, opts)
