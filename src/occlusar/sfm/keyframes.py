"""Which frames of a video to reconstruct from: sharp ones, with parallax between neighbours, chained by overlap.

A pure core on arrays (the video is measured by `sfm/video_frames.py`):

- sharpness per frame, (N,) float: the variance of the Laplacian of the grey frame. A frame is blurred when
  its sharpness falls below `blur_ratio` x the median of its `blur_window` neighbours on each side (motion
  blur is relative: a dull scene is dull in every frame, a jerk of the camera blurs a few).
- point tracks per frame: `FrameTracks(ids (M,) int64, xy (M, 2) float32)`, KLT tracks with persistent ids
  in the analysis image's pixels. Between two frames a and b the common ids give:
  overlap = common / tracks of a; parallax = the 75th percentile of |x_b - H x_a| / image diagonal, with H
  the RANSAC homography of the common tracks. A homography explains a pure rotation (and a plane), so what
  it leaves is the parallax that triangulation needs; a camera turning on the spot has none.

Selection walks the video from the first sharp frame: the next keyframe is the first sharp frame whose
parallax from the current keyframe reaches `min_parallax`, or, when the overlap would fall below
`min_overlap` first, the last sharp frame that still overlaps enough (so that neighbours always chain);
the last sharp frame of the video ends the chain when it adds half a step. Blurred frames are never keyframes. With more keyframes than `max_frames`, the parallax step is raised
(bisection) until they fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

MIN_KEYFRAMES = 3
"""Fewest keyframes worth reconstructing (two views give a fragile model, one none)."""
MIN_VIDEO_FRAMES = 5
"""A video with fewer frames than this is too short to choose from."""


@dataclass(frozen=True)
class KeyframeConfig:
    """Options of the keyframe choice (fractions are of the analysis image's diagonal)."""

    max_frames: int = 0
    """Most keyframes (0: `default_max_frames` of the video's length)."""
    every: int = 0
    """Instead of the parallax rule: one keyframe per `every` frames, the sharpest of each block (0: off)."""
    min_parallax: float = 0.02
    """Parallax step between neighbouring keyframes (75th percentile after the homography, of the diagonal)."""
    min_overlap: float = 0.5
    """Fewest tracks of a keyframe still seen in the next one (fraction)."""
    blur_ratio: float = 0.6
    """A frame whose sharpness is below this x its neighbours' median is blurred."""
    blur_window: int = 7
    """Neighbours on each side for that median."""
    analysis_side: int = 640
    """Longer side (px) of the grey frames measured (sharpness, tracks)."""


@dataclass(frozen=True)
class FrameTracks:
    """KLT tracks in one frame: ids (M,) int64 (persistent along the video), xy (M, 2) float32 pixels."""

    ids: np.ndarray
    xy: np.ndarray


@dataclass(frozen=True)
class Motion:
    """Between two frames: overlap (fraction of the first frame's tracks still seen), parallax (fraction of
    the diagonal, nan when too few common tracks), common (number of common tracks)."""

    overlap: float
    parallax: float
    common: int


def default_max_frames(duration_s: float, n_frames: int) -> int:
    """Most keyframes for a video of `duration_s` seconds: 5 per second, at least 30, at most 300 (and never
    more than its frames)."""
    return int(min(n_frames, max(30, min(300, round(5 * duration_s)))))


def laplacian_sharpness(gray: np.ndarray) -> float:
    """Variance of the Laplacian of gray (H, W) uint8: high for crisp edges, low for motion or focus blur."""
    import cv2

    return float(cv2.Laplacian(gray, cv2.CV_64F, ksize=3).var())


def blurred_frames(sharpness: np.ndarray, ratio: float = 0.6, window: int = 7) -> np.ndarray:
    """(N,) bool: frames whose sharpness (N,) is below `ratio` x the median of the `window` frames on each
    side (the frame itself excluded)."""
    s = np.asarray(sharpness, float)
    out = np.zeros(len(s), bool)
    for i in range(len(s)):
        nb = np.concatenate([s[max(0, i - window) : i], s[i + 1 : i + 1 + window]])
        if len(nb):
            out[i] = s[i] < ratio * float(np.median(nb))
    return out


def motion(a: FrameTracks, b: FrameTracks, diag: float) -> Motion:
    """Overlap and parallax from frame a to frame b (see the module doc)."""
    import cv2

    common, ia, ib = np.intersect1d(a.ids, b.ids, assume_unique=True, return_indices=True)
    overlap = len(common) / max(len(a.ids), 1)
    if len(common) < 8:
        return Motion(overlap, float("nan"), len(common))
    pa = np.ascontiguousarray(a.xy[ia], np.float64)
    pb = np.ascontiguousarray(b.xy[ib], np.float64)
    H, _ = cv2.findHomography(pa, pb, cv2.RANSAC, 0.002 * diag, maxIters=300, confidence=0.99)
    if H is None:
        return Motion(overlap, float("nan"), len(common))
    q = np.c_[pa, np.ones(len(pa))] @ H.T
    with np.errstate(divide="ignore", invalid="ignore"):
        res = np.linalg.norm(q[:, :2] / q[:, 2:3] - pb, axis=1)
    res = res[np.isfinite(res)]
    par = float(np.percentile(res, 75)) / diag if len(res) else float("nan")
    return Motion(overlap, par, len(common))


class _Motions:
    """motion(k, j) computed once per pair (the bisection reruns the walk)."""

    def __init__(self, tracks: list[FrameTracks], diag: float):
        self.tracks, self.diag, self._cache = tracks, diag, {}

    def __call__(self, k: int, j: int) -> Motion:
        if (k, j) not in self._cache:
            self._cache[(k, j)] = motion(self.tracks[k], self.tracks[j], self.diag)
        return self._cache[(k, j)]


def walk(blurred: np.ndarray, motions, min_parallax: float, min_overlap: float) -> list[int]:
    """Keyframe indices by the parallax rule (module doc); `motions(k, j)` -> Motion."""
    sharp = np.flatnonzero(~np.asarray(blurred, bool))
    if len(sharp) == 0:
        return []
    keys = [int(sharp[0])]
    k, last_ok = keys[0], None
    for j in sharp[1:]:
        j = int(j)
        if j <= k:
            continue
        m = motions(k, j)
        if m.overlap < min_overlap:
            nxt = last_ok if last_ok is not None else j
        elif np.isfinite(m.parallax) and m.parallax >= min_parallax:
            nxt = j
        else:
            last_ok = j
            continue
        keys.append(nxt)
        k, last_ok = nxt, None
        if nxt != j:  # j itself is judged again from the new keyframe
            m = motions(k, j)
            if m.overlap < min_overlap or (np.isfinite(m.parallax) and m.parallax >= min_parallax):
                keys.append(j)
                k = j
            else:
                last_ok = j
    tail = int(sharp[-1])
    if tail > k:  # the video's end: kept when it adds half a step of parallax (or the chain needs it)
        m = motions(k, tail)
        if m.overlap < min_overlap or (np.isfinite(m.parallax) and m.parallax >= 0.5 * min_parallax):
            keys.append(tail)
    return keys


def every_keyframes(sharpness: np.ndarray, blurred: np.ndarray, every: int) -> list[int]:
    """One keyframe per block of `every` frames: the sharpest frame of the block that is not blurred (a block
    of blurred frames only gives none)."""
    s = np.asarray(sharpness, float)
    keys = []
    for start in range(0, len(s), every):
        idx = np.arange(start, min(start + every, len(s)))
        idx = idx[~np.asarray(blurred, bool)[idx]]
        if len(idx):
            keys.append(int(idx[np.argmax(s[idx])]))
    return keys


@dataclass(frozen=True)
class Selection:
    """The keyframes (sorted frame indices), the blurred frames (N,) bool, the parallax step used (nan with
    `every`), and the largest parallax seen from the first keyframe (fraction of the diagonal)."""

    keyframes: list[int]
    blurred: np.ndarray
    min_parallax: float
    max_parallax_seen: float


def select_keyframes(
    sharpness: np.ndarray, tracks: list[FrameTracks], diag: float, cfg: KeyframeConfig, max_frames: int
) -> Selection:
    """Choose the keyframes of a video measured as `sharpness` (N,) and `tracks` (N FrameTracks, analysis
    pixels, image diagonal `diag`), at most `max_frames`. InputError when the video is too short or the
    camera barely moves (fewer than MIN_KEYFRAMES keyframes)."""
    n = len(sharpness)
    if n < MIN_VIDEO_FRAMES:
        raise InputError(
            f"the video is too short: {n} frame{'s' * (n != 1)}, at least {MIN_VIDEO_FRAMES} are needed "
            "to choose keyframes from"
        )
    blurred = blurred_frames(sharpness, cfg.blur_ratio, cfg.blur_window)
    motions = _Motions(tracks, diag)
    if cfg.every > 0:
        keys = every_keyframes(sharpness, blurred, cfg.every)
        if len(keys) > max_frames:
            keys = [keys[i] for i in np.unique(np.linspace(0, len(keys) - 1, max_frames).round().astype(int))]
        step = float("nan")
    else:
        step = cfg.min_parallax
        keys = walk(blurred, motions, step, cfg.min_overlap)
        if len(keys) > max_frames:
            lo, hi = step, step
            while len(walk(blurred, motions, hi, cfg.min_overlap)) > max_frames and hi < 1.0:
                lo, hi = hi, hi * 2
            for _ in range(10):  # a step within 7 % of the tightest is close enough
                mid = np.sqrt(lo * hi)
                lo, hi = (mid, hi) if len(walk(blurred, motions, mid, cfg.min_overlap)) > max_frames else (lo, mid)
            step = hi
            keys = walk(blurred, motions, step, cfg.min_overlap)[:max_frames]
    seen = _max_parallax(keys, blurred, motions)
    if len(keys) < MIN_KEYFRAMES:
        if seen < cfg.min_parallax:
            raise InputError(
                f"no parallax: the camera barely moves in this video (at most {100 * seen:.2f} % of the "
                f"image diagonal between frames, {100 * cfg.min_parallax:g} % needed); film while "
                "moving around the scene, not turning on the spot"
            )
        raise InputError(
            f"only {len(keys)} usable keyframe{'s' * (len(keys) != 1)} in the video ({int(blurred.sum())} "
            f"of {n} frames blurred); at least {MIN_KEYFRAMES} are needed"
        )
    return Selection(keys, blurred, step, seen)


def _max_parallax(keys: list[int], blurred: np.ndarray, motions) -> float:
    """The largest parallax between neighbouring keyframes, or from the first keyframe to any sharp frame when
    there is only one (0 when nothing could be measured)."""
    if len(keys) >= 2:
        vals = [motions(a, b).parallax for a, b in zip(keys, keys[1:])]
    elif keys:
        vals = [motions(keys[0], int(j)).parallax for j in np.flatnonzero(~blurred) if j > keys[0]]
    else:
        vals = []
    vals = [v for v in vals if np.isfinite(v)]
    return max(vals) if vals else 0.0
