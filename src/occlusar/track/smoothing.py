"""Pose smoothing without lag: an adaptive alpha-beta filter with a constant-velocity model on camera poses.

Each frame the filter predicts the pose from its own pose and velocity, and moves towards the measured pose
by a gain alpha that grows with the surprise (residual / expected jitter): jitter of a few hundredths of a
degree is averaged out, a real change of motion passes at once. A constant-velocity motion has no lag at
all (the prediction is exact), unlike an exponential or One Euro filter. Rotation is filtered on SO(3)
(rotation vectors of the residual), the camera centre in the world frame, in units of the scene depth so
the parameters do not depend on the reconstruction's scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import camera_center, se3


@dataclass
class SmootherConfig:
    """Adaptive alpha-beta filter parameters."""

    jitter_deg: float = 0.02
    """Expected per-frame rotation noise of the tracker."""
    jitter_frac: float = 0.0005
    """Expected per-frame camera-centre noise, as a fraction of the scene depth."""
    alpha_min: float = 0.25
    """Gain for a residual at the jitter level (lower = smoother)."""


def _gain(residual: float, jitter: float, alpha_min: float) -> float:
    """alpha_min for residuals at the jitter level, rising to 1 for residuals of a few times the jitter."""
    x = residual / (3.0 * jitter)
    return float(alpha_min + (1.0 - alpha_min) * min(1.0, x * x))


class PoseSmoother:
    """Filters a stream of cam_from_world (4, 4); call `reset()` after a lost frame (no smoothing across gaps)."""

    def __init__(self, cfg: SmootherConfig | None = None):
        self.cfg = cfg or SmootherConfig()
        self.reset()

    def reset(self) -> None:
        self._R = None  # world_from_cam rotation of the last output
        self._c = None  # camera centre of the last output
        self._w = np.zeros(3)  # rotation per frame (rotation vector, camera frame)
        self._v = np.zeros(3)  # centre motion per frame (world frame)

    def __call__(self, cam_from_world: np.ndarray, depth: float) -> np.ndarray:
        """The smoothed cam_from_world for this measurement; `depth` = median scene depth (scale of motion)."""
        R, c = cam_from_world[:3, :3].T, camera_center(cam_from_world)
        if self._R is None:
            self._R, self._c = R, c
            return cam_from_world.copy()
        from scipy.spatial.transform import Rotation  # scipy.spatial is off the composite's start-up path

        cfg = self.cfg
        R_p = self._R @ Rotation.from_rotvec(self._w).as_matrix()
        c_p = self._c + self._v
        r_rot = Rotation.from_matrix(R_p.T @ R).as_rotvec()
        r_c = c - c_p
        a_r = _gain(np.degrees(np.linalg.norm(r_rot)), cfg.jitter_deg, cfg.alpha_min)
        a_t = _gain(np.linalg.norm(r_c) / max(depth, 1e-12), cfg.jitter_frac, cfg.alpha_min)
        b_r, b_t = a_r * a_r / (2 - a_r), a_t * a_t / (2 - a_t)  # critically damped alpha-beta pairs
        self._R = R_p @ Rotation.from_rotvec(a_r * r_rot).as_matrix()
        self._w = self._w + b_r * r_rot
        self._c = c_p + a_t * r_c
        self._v = self._v + b_t * r_c
        return se3(self._R.T, -self._R.T @ self._c)
