"""`--transforms transforms.json`: the tracked frames for nerfstudio (and other neural rendering tools).

nerfstudio's data format: `fl_x, fl_y, cx, cy, w, h` (pixels; its rays pass through pixel index + 0.5, the
COLMAP convention occlusar's intrinsics use, so cx, cy are written as they are), `camera_model` "OPENCV"
with k1, k2, p1, p2, and per frame `file_path` (relative to the JSON) and `transform_matrix`: camera-to-world
with OpenGL camera axes (x right, y up, z backward), world = the scene frame (z up). Only frames with a
pose are listed; with a video its frames are written as `images/frame_00001.png`... (numbered from 1
like the other exports), else the file paths name those images without writing them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..video_io import open_frames
from .cameras import gl_world_from_cam
from .scene import CameraTrack

IMAGES_DIR = "images"


def frame_file(frame_number: int) -> str:
    return f"{IMAGES_DIR}/frame_{frame_number:05d}.png"


def transforms(track: CameraTrack) -> dict:
    """The transforms.json content."""
    cam = track.camera
    fx, fy, cx, cy = cam.params()
    k1, k2, p1, p2 = cam.dist
    frames = [
        {
            "file_path": frame_file(int(f)),
            "transform_matrix": gl_world_from_cam(T).tolist(),
            "occlusar_time_s": float(t),
        }
        for f, ok, T, t in zip(track.frame_numbers, track.tracked, track.world_from_cam, track.times)
        if ok
    ]
    return {
        "camera_model": "OPENCV",
        "fl_x": fx,
        "fl_y": fy,
        "cx": cx,
        "cy": cy,
        "w": cam.width,
        "h": cam.height,
        "k1": k1,
        "k2": k2,
        "p1": p1,
        "p2": p2,
        "frames": frames,
    }


def write_transforms(path: Path, track: CameraTrack, video: Path | None) -> int:
    """Write transforms.json (and, with `video`, the posed frames under images/ beside it); returns the
    number of frames written."""
    data = transforms(track)
    if video is not None:
        _write_images(Path(path).parent / IMAGES_DIR, video, track)
    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(data, indent=1))
    return len(data["frames"])


def _write_images(folder: Path, video: Path, track: CameraTrack) -> None:
    import cv2

    keep = set(np.flatnonzero(track.tracked).tolist())
    with atomic_path(folder) as tmp:
        Path(tmp).mkdir(parents=True)
        for i, _, rgb in open_frames(video, track.fps).frames():
            if i in keep:
                name = Path(frame_file(i + 1)).name
                if not cv2.imwrite(str(Path(tmp) / name), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
                    raise OSError(f"could not write {folder / name}")
