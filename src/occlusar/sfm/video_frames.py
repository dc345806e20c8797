"""Keyframes stage: measure a video (sharpness, KLT tracks), choose its keyframes (`sfm/keyframes.py`) and
write them as the photos of the reconstruction.

Outputs (paths from `Workspace`)::

    keyframes/frame_000012.jpg ...   the chosen frames as shown (the container's rotation applied), JPEG q95,
                                     named by their frame index (0-based, decoding order)
    keyframes.json                   the record below (written atomically, after the frames)

keyframes.json: {"version": 1, "video": absolute path, "fingerprint": the video file's, "frames": N decoded,
"duration_s": last frame time, "fps": mean rate (frames - 1) / duration, "rotation": degrees counter-clockwise
applied, "width"/"height": displayed size, "blurred": [frame indices judged blurred], "min_parallax": the
parallax step used (fraction of the image diagonal; null with --every), "keyframes": [{"name", "frame",
"time_s", "sharpness"}, ...]}. Times come from the frames' presentation timestamps, seconds from the first
frame, so a variable frame rate keeps true times.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, write_json
from ..console import progress
from ..errors import InputError
from ..video_io import FrameSource, decoded_frames, open_frames
from ..workspace import Workspace, fingerprint_files
from .keyframes import FrameTracks, KeyframeConfig, default_max_frames, laplacian_sharpness, select_keyframes

log = logging.getLogger(__name__)

STAGE = "keyframes"
KEYFRAMES_VERSION = 1
JPEG_QUALITY = 95
MAX_TRACKS = 400
"""KLT corners kept per analysed frame (replenished below 70 %)."""


@dataclass(frozen=True)
class KeyframesResult:
    folder: Path
    """The keyframe images (the reconstruction's photos)."""
    record: dict
    """keyframes.json as written (module doc)."""
    skipped: bool = False


def keyframe_name(frame: int) -> str:
    """File name of the keyframe of video frame `frame` (0-based)."""
    return f"frame_{frame:06d}.jpg"


def open_video(path: Path) -> FrameSource:
    """The video file at `path` (InputError when missing, unreadable or without frames)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"video {path} does not exist" if not path.exists() else f"{path} is not a video file")
    return open_frames(path)


def run_keyframes(ws: Workspace, video: Path, cfg: KeyframeConfig, force: bool = False) -> KeyframesResult:
    """Choose and write the keyframes of `video` into `ws` (binds the workspace to this video)."""
    video = Path(video).resolve()
    source = open_video(video)
    fingerprint = fingerprint_files([video])
    ws.bind_source("video", video, fingerprint, force=force)
    with ws.run_stage(STAGE, cfg, {"video": fingerprint}, force=force) as st:
        if st.skipped:
            return KeyframesResult(ws.keyframes_dir, read_keyframes(ws), skipped=True)
        times, sharp, tracks, diag = measure_video(source, cfg.analysis_side)
        duration = float(times[-1]) if len(times) else 0.0
        max_frames = cfg.max_frames or default_max_frames(duration, len(times))
        try:
            sel = select_keyframes(sharp, tracks, diag, cfg, max_frames)
        except InputError as e:
            raise InputError(f"{video.name}: {e}") from e
        log.info("%d keyframes of %d frames (%d blurred)", len(sel.keyframes), len(times), int(sel.blurred.sum()))
        with atomic_path(ws.keyframes_dir) as tmp:
            tmp.mkdir()
            _write_frames(source, sel.keyframes, tmp)
        record = {
            "version": KEYFRAMES_VERSION,
            "video": str(video),
            "fingerprint": fingerprint,
            "frames": len(times),
            "duration_s": round(duration, 6),
            "fps": round((len(times) - 1) / duration, 4) if duration > 0 else source.fps,
            "rotation": source.rotation,
            "width": source.width,
            "height": source.height,
            "max_frames": max_frames,
            "blurred": [int(i) for i in np.flatnonzero(sel.blurred)],
            "min_parallax": None if not np.isfinite(sel.min_parallax) else round(sel.min_parallax, 5),
            "keyframes": [
                {
                    "name": keyframe_name(i),
                    "frame": int(i),
                    "time_s": round(float(times[i]), 6),
                    "sharpness": round(float(sharp[i]), 2),
                }
                for i in sel.keyframes
            ],
        }
        write_json(ws.keyframes_path, record)
        st.outputs = {"keyframes": ws.keyframes_dir, "record": ws.keyframes_path}
        st.stats = {
            "frames": len(times),
            "keyframes": len(sel.keyframes),
            "blurred": int(sel.blurred.sum()),
            "max_frames": max_frames,
            "min_parallax": record["min_parallax"],
        }
    return KeyframesResult(ws.keyframes_dir, record)


def read_keyframes(ws: Workspace) -> dict:
    """keyframes.json of a video workspace (module doc); InputError when it has none."""
    import json

    try:
        return json.loads(ws.keyframes_path.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"workspace {ws.root} has no readable keyframe record ({e}); rerun reconstruct") from e


def measure_video(source: FrameSource, side: int) -> tuple[np.ndarray, np.ndarray, list[FrameTracks], float]:
    """Decode every frame once: times (N,) s, sharpness (N,), KLT tracks (N FrameTracks) on grey frames
    downscaled to `side` px (longer side), and that image's diagonal."""
    import cv2

    times, sharp, tracks = [], [], []
    prev, xy, ids, next_id, diag = None, np.zeros((0, 2), np.float32), np.zeros(0, np.int64), 0, 0.0
    for _i, t, rgb in progress(decoded_frames(source), total=source.count or None, desc="measure", unit="frame"):
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        s = min(1.0, side / max(gray.shape))
        if s < 1.0:
            gray = cv2.resize(gray, (round(gray.shape[1] * s), round(gray.shape[0] * s)), interpolation=cv2.INTER_AREA)
        diag = float(np.hypot(*gray.shape))
        if prev is not None and len(xy):
            xy, ids = _klt(prev, gray, xy, ids)
        if len(xy) < 0.7 * MAX_TRACKS:
            new = _corners(gray, xy, MAX_TRACKS - len(xy), diag)
            xy = np.vstack([xy, new]).astype(np.float32)
            ids = np.concatenate([ids, np.arange(next_id, next_id + len(new))])
            next_id += len(new)
        times.append(t)
        sharp.append(laplacian_sharpness(gray))
        tracks.append(FrameTracks(ids.copy(), xy.copy()))
        prev = gray
    if not times:
        raise InputError(f"video {source.path} has no frames")
    return np.array(times), np.array(sharp), tracks, diag


def _klt(prev: np.ndarray, gray: np.ndarray, xy: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tracks of `prev` followed into `gray` (pyramidal KLT, forward-backward checked within 1 px)."""
    import cv2

    p0 = xy.reshape(-1, 1, 2).astype(np.float32)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, gray, p0, None, winSize=(21, 21), maxLevel=3)
    if p1 is None:
        return np.zeros((0, 2), np.float32), np.zeros(0, np.int64)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(gray, prev, p1, None, winSize=(21, 21), maxLevel=3)
    p1, back = p1.reshape(-1, 2), back.reshape(-1, 2)
    h, w = gray.shape
    ok = (
        (st.ravel() == 1)
        & (st2.ravel() == 1)
        & (np.linalg.norm(back - xy, axis=1) < 1.0)
        & (p1[:, 0] >= 0)
        & (p1[:, 1] >= 0)
        & (p1[:, 0] < w)
        & (p1[:, 1] < h)
    )
    return p1[ok], ids[ok]


def _corners(gray: np.ndarray, xy: np.ndarray, n: int, diag: float) -> np.ndarray:
    """Up to `n` new Shi-Tomasi corners (K, 2) away from the existing tracks `xy`."""
    import cv2

    if n <= 0:
        return np.zeros((0, 2), np.float32)
    dist = max(4, int(diag / 60))
    mask = np.full(gray.shape, 255, np.uint8)
    for x, y in xy:
        cv2.circle(mask, (int(x), int(y)), dist, 0, -1)
    c = cv2.goodFeaturesToTrack(gray, n, 0.01, dist, mask=mask, blockSize=7)
    return np.zeros((0, 2), np.float32) if c is None else c.reshape(-1, 2).astype(np.float32)


def _write_frames(source: FrameSource, keyframes: list[int], folder: Path) -> None:
    """Decode the video again and write the keyframes (as shown) into `folder`."""
    from PIL import Image

    want = set(keyframes)
    last = max(keyframes)
    bar = progress(total=len(keyframes), desc="keyframes", unit="img")
    try:
        for i, _, rgb in decoded_frames(source):
            if i in want:
                Image.fromarray(rgb).save(folder / keyframe_name(i), quality=JPEG_QUALITY)
                bar.update(1)
            if i >= last:
                break
    finally:
        bar.close()
    missing = want - {int(p.stem.split("_")[1]) for p in folder.glob("frame_*.jpg")}
    if missing:
        raise InputError(f"video {source.path} decoded differently the second time: frame {min(missing)} missing")
