"""Pose files in TUM format: `t tx ty tz qx qy qz qw` = world_from_cam, OpenCV camera axes.

A frame without a pose is written `t nan nan nan nan nan nan nan`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .errors import InputError
from .geometry import R_from_quat_xyzw, quat_xyzw_from_R, se3


def write_tum(path: str | Path, times: np.ndarray, world_from_cam: list[np.ndarray | None]) -> None:
    """Write one line per frame; `world_from_cam[i]` is a (4, 4) array or None (no pose)."""
    lines = []
    for t, T in zip(times, world_from_cam):
        if T is None or not np.all(np.isfinite(T)):
            lines.append(f"{t:.6f} " + " ".join(["nan"] * 7))
        else:
            q = quat_xyzw_from_R(T[:3, :3])
            vals = list(T[:3, 3]) + list(q)
            lines.append(f"{t:.6f} " + " ".join(f"{v:.9f}" for v in vals))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM file: times (N,) and world_from_cam (N, 4, 4), all-NaN matrices for missing poses."""
    times, poses = [], []
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise InputError(f"cannot read pose file {path}: {e.strerror}") from e
    for ln, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 8:
            raise InputError(f"{path}:{ln}: expected 8 numbers 't tx ty tz qx qy qz qw', got {len(parts)}")
        vals = np.array([float(v) for v in parts])
        times.append(vals[0])
        if np.any(np.isnan(vals[1:])):
            poses.append(np.full((4, 4), np.nan))
        else:
            poses.append(se3(R_from_quat_xyzw(vals[4:8]), vals[1:4]))
    return np.array(times), np.array(poses).reshape(-1, 4, 4)
