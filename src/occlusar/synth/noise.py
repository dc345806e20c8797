"""Kinect-like depth corruption: depth-dependent gaussian noise, disparity quantisation, edge holes, dropouts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class KinectNoise:
    """Parameters of the structured-light depth error model (Nguyen et al. 2012; Khoshelham & Elberink 2012).

    sigma(z) = sigma0 + sigma2 * (z - 0.4)^2 metres; disparity quantised to `subpixel` px with focal
    `focal_px` and baseline `baseline_m`; pixels within `edge_px` of a depth jump > `edge_jump_m` dropped;
    a fraction `dropout` of pixels dropped at random, in small blobs.
    """

    sigma0: float = 0.0012
    sigma2: float = 0.0019
    focal_px: float = 580.0
    baseline_m: float = 0.075
    subpixel: float = 1.0 / 8.0
    edge_jump_m: float = 0.05
    edge_px: int = 2
    dropout: float = 0.01


def corrupt_depth(depth: np.ndarray, rng: np.random.Generator, p: KinectNoise = KinectNoise()) -> np.ndarray:
    """Noisy copy of a depth map (H, W) float32 metres (0 = no reading)."""
    import cv2

    z = depth.astype(np.float64)
    valid = z > 0
    noisy = z + rng.normal(0, 1, z.shape) * (p.sigma0 + p.sigma2 * (z - 0.4) ** 2)
    fb = p.focal_px * p.baseline_m
    disp = np.where(valid, fb / np.maximum(noisy, 1e-3), 0)
    disp = np.round(disp / p.subpixel) * p.subpixel
    noisy = np.where(disp > 0, fb / np.maximum(disp, 1e-9), 0)
    # holes along depth discontinuities (and at the border of empty regions)
    zf = np.where(valid, z, 0).astype(np.float32)
    jump = np.maximum(
        np.abs(cv2.Sobel(zf, cv2.CV_32F, 1, 0, ksize=1)), np.abs(cv2.Sobel(zf, cv2.CV_32F, 0, 1, ksize=1))
    )
    edges = (jump > p.edge_jump_m).astype(np.uint8)
    edges = cv2.dilate(edges, np.ones((2 * p.edge_px + 1,) * 2, np.uint8)) > 0
    # random dropouts in small blobs
    seeds = (rng.random(z.shape) < p.dropout / 9).astype(np.uint8)
    blobs = cv2.dilate(seeds, np.ones((3, 3), np.uint8)) > 0
    noisy[edges | blobs | ~valid] = 0
    return noisy.astype(np.float32)
