"""Pose files in TUM format: `t tx ty tz qx qy qz qw` = world_from_cam, OpenCV camera axes.

A frame without a pose is written `t nan nan nan nan nan nan nan`. A file may start with a comment line
`# camera {JSON}`: the camera the poses were made with (`Camera.to_json`, COLMAP's pixel convention, the
frames' size), as composite writes it, so that `export` needs no --intrinsics.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .camera import Camera
from .errors import InputError
from .geometry import R_from_quat_xyzw, quat_xyzw_from_R, se3

CAMERA_COMMENT = "# camera "
"""Start of the comment line that carries the poses' camera (`write_tum(..., camera=)`, `read_tum_camera`)."""


def write_tum(
    path: str | Path, times: np.ndarray, world_from_cam: list[np.ndarray | None], camera: Camera | None = None
) -> None:
    """Write one line per frame; `world_from_cam[i]` is a (4, 4) array or None (no pose); `camera`: the
    frames' camera, written first as a `# camera {JSON}` comment."""
    lines = [] if camera is None else [CAMERA_COMMENT + json.dumps(camera.to_json())]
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
    """Read a TUM file: times (N,) and world_from_cam (N, 4, 4), all-NaN matrices for missing poses.

    InputError naming the file (and the line) when it is not a text file of 8 numbers per line, or a
    pose has an infinite value or a zero quaternion. A line with any NaN is a frame without a pose.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(f"cannot read pose file {path}: {e.strerror}") from e
    if b"\x00" in data:
        raise InputError(f"pose file {path} is binary, not a TUM text file ('t tx ty tz qx qy qz qw' per line)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"pose file {path} is not UTF-8 text (byte {e.start}): not a TUM pose file") from e
    times, poses = [], []
    for ln, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        times_i, pose = _parse_line(line, f"{path}:{ln}")
        times.append(times_i)
        poses.append(pose)
    return np.array(times), np.array(poses).reshape(-1, 4, 4)


def read_tum_camera(path: str | Path) -> Camera | None:
    """The camera a TUM file carries in its `# camera {JSON}` comment (see `write_tum`), or None when it has
    none; InputError naming the file when the comment is there but unreadable."""
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                line = line.strip()
                if line and not line.startswith("#"):
                    return None  # the comment comes before the poses
                if line.startswith(CAMERA_COMMENT):
                    return _camera_of_comment(line[len(CAMERA_COMMENT) :], path)
    except (OSError, UnicodeDecodeError):
        return None  # read_tum reports an unreadable file
    return None


def _camera_of_comment(text: str, path) -> Camera:
    try:
        d = json.loads(text)
        return Camera.from_K(
            np.asarray(d["K"], dtype=np.float64).reshape(3, 3),
            int(d["width"]),
            int(d["height"]),
            dist=d.get("dist"),
            convention=str(d.get("convention", "COLMAP")).lower(),
        )
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise InputError(
            f"pose file {path}: its '# camera' line is not a camera ({e.__class__.__name__}: {e}); "
            "remove the line or pass --intrinsics"
        ) from e


def _parse_line(line: str, where: str) -> tuple[float, np.ndarray]:
    """(t, world_from_cam (4, 4)) of one TUM line; all-NaN pose when the line has a NaN."""
    parts = line.split()
    if len(parts) != 8:
        raise InputError(f"{where}: expected 8 numbers 't tx ty tz qx qy qz qw', got {len(parts)}")
    try:
        vals = np.array([float(v) for v in parts])
    except ValueError:
        raise InputError(f"{where}: expected 8 numbers 't tx ty tz qx qy qz qw', got {line[:60]!r}") from None
    if not np.isfinite(vals[0]):
        raise InputError(f"{where}: the timestamp must be a finite number, got {parts[0]}")
    if np.any(np.isnan(vals[1:])):
        return vals[0], np.full((4, 4), np.nan)
    if not np.all(np.isfinite(vals[1:])):
        raise InputError(f"{where}: infinite pose value (write nan for a frame without a pose)")
    m = float(np.abs(vals[4:8]).max())
    q = vals[4:8] / m if m > 0 else vals[4:8]  # scaled first: the norm of 1e200-sized values overflows
    n = m * np.linalg.norm(q)
    if not n > 1e-6:  # R_from_quat_xyzw would fail on it; a quaternion of norm 0 is no rotation at all
        raise InputError(f"{where}: zero quaternion (qx qy qz qw = {' '.join(parts[4:8])}): not a rotation")
    return vals[0], se3(R_from_quat_xyzw(q / np.linalg.norm(q)), vals[1:4])
