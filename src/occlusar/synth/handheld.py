"""A handheld-like video: the standard sweep with a hand's shake, motion blur on a few frames.

The shake is smooth (sums of sinusoids at 0.4-3 cycles per second with seeded phases): about 1.5 cm of
position and 0.6 deg of rotation, what a walking hand adds to a planned path. The blurred frames are a
camera jerk during the exposure: a linear blur of 8-16 px (at 640 px wide) in a random direction, which a
short rotation blurs the whole image into; the truth pose of such a frame is the pose at its middle.
"""

from __future__ import annotations

import numpy as np

from .scene import video_path

SHAKE_M = 0.015
"""Largest position shake (m) on each axis."""
SHAKE_DEG = 0.6
"""Largest rotation shake (deg) about each camera axis."""
BLUR_PX = (8.0, 16.0)
"""Length range (px at 640 px wide) of the motion blur of a blurred frame."""


def _smooth_noise(rng: np.random.Generator, n: int, fps: float, dims: int) -> np.ndarray:
    """(n, dims) smooth noise in [-1, 1]: four sinusoids per dimension at 0.4-3 Hz with random phases."""
    t = np.arange(n) / fps
    freq = rng.uniform(0.4, 3.0, (4, dims))
    phase = rng.uniform(0, 2 * np.pi, (4, dims))
    amp = rng.uniform(0.5, 1.0, (4, dims))
    x = (amp[None] * np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None])).sum(1)
    return x / amp.sum(0)[None]


def handheld_path(n: int, seed: int = 0, fps: float = 30.0) -> list[np.ndarray]:
    """world_from_cam (4, 4) of `n` frames: `scene.video_path` with a seeded hand shake (module doc)."""
    rng = np.random.default_rng(seed + 17)  # its own generator: the scene's stays as it is
    dpos = SHAKE_M * _smooth_noise(rng, n, fps, 3)
    drot = SHAKE_DEG * _smooth_noise(rng, n, fps, 3)
    out = []
    for T, dp, dr in zip(video_path(n), dpos, drot):
        T = T.copy()
        T[:3, :3] = T[:3, :3] @ _rotation_deg(dr)  # about the camera's own axes
        T[:3, 3] += dp
        out.append(T)
    return out


def _rotation_deg(angles) -> np.ndarray:
    """(3, 3) rotation by small angles (deg) about x, y, z (Rodrigues of the angle vector)."""
    import cv2

    return cv2.Rodrigues(np.radians(np.asarray(angles, np.float64)).reshape(3, 1))[0]


def blur_plan(n: int, fraction: float, seed: int = 0, width: int = 640) -> dict[int, tuple[float, float]]:
    """{frame: (blur length px, direction deg)} for round(fraction * n) frames, none of the first and last 3
    and no two adjacent (a jerk blurs one frame; its neighbours stay sharp)."""
    k = int(round(fraction * n))
    if k <= 0 or n < 8:
        return {}
    rng = np.random.default_rng(seed + 29)
    candidates = list(range(3, n - 3))
    rng.shuffle(candidates)
    chosen: list[int] = []
    for c in candidates:
        if len(chosen) == k:
            break
        if all(abs(c - o) > 1 for o in chosen):
            chosen.append(c)
    s = width / 640.0
    return {int(i): (float(rng.uniform(*BLUR_PX) * s), float(rng.uniform(0, 180))) for i in sorted(chosen)}


def motion_blur(rgb: np.ndarray, length_px: float, angle_deg: float) -> np.ndarray:
    """rgb (H, W, 3) uint8 blurred along a line of `length_px` at `angle_deg` (image x towards y)."""
    import cv2

    size = int(np.ceil(length_px)) | 1
    kernel = np.zeros((size, size), np.float32)
    c = size // 2
    a = np.radians(angle_deg)
    for t in np.linspace(-length_px / 2, length_px / 2, 4 * size):
        x, y = c + t * np.cos(a), c + t * np.sin(a)
        kernel[int(round(np.clip(y, 0, size - 1))), int(round(np.clip(x, 0, size - 1)))] = 1.0
    kernel /= kernel.sum()
    return cv2.filter2D(rgb, -1, kernel, borderType=cv2.BORDER_REFLECT)


def video_only_config(cfg, blur_fraction: float = 0.1, rotation: int = 270):
    """`occlusar synth --video-only`: `cfg` (a SynthConfig) as a phone video and nothing else: no photos, no
    RGB-D, no frame folder; the handheld path with `blur_fraction` of the frames motion-blurred; portrait
    (a landscape --video-size is turned) stored landscape with a `rotation` display tag, as phones write it."""
    from dataclasses import replace

    w, h = cfg.video_width, cfg.video_height
    return replace(
        cfg,
        n_photos=0,
        rgbd=False,
        video_frames=False,
        video_path="handheld",
        blur_frames=blur_fraction,
        video_rotation=rotation,
        video_width=min(w, h),
        video_height=max(w, h),
    )
