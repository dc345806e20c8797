"""Tracking states per frame, as model-target trackers report them: TRACKED, LIMITED, LOST; the CSV and summary.

TRACKED: a pose from enough inliers that are spread over the frame. LIMITED: a pose, but from few inliers,
from inliers bunched in a small part of the frame, or predicted from the motion (no measurement). LOST: no
pose (the frame is passed through unchanged by the compositor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_path

TRACKED, LIMITED, LOST = "TRACKED", "LIMITED", "LOST"
STATES = (TRACKED, LIMITED, LOST)


@dataclass(frozen=True)
class StateConfig:
    """Thresholds between TRACKED and LIMITED."""

    min_inliers: int = 40
    """Fewer PnP inliers than this: LIMITED."""
    min_spread: float = 0.08
    """Inliers whose 10-90 percentile box covers less than this fraction of the frame: LIMITED."""


def spread_fraction(xy: np.ndarray, width: int, height: int) -> float:
    """Fraction of the frame covered by the 10-90 percentile box of pixel positions xy (N, 2)."""
    n = len(xy)
    if n < 4:
        return 0.0
    lo, hi = percentiles_10_90(np.asarray(xy))
    return float(np.prod(np.maximum(hi - lo, 0.0)) / (width * height))


def percentiles_10_90(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`np.percentile(xy, 10, axis=0)` and `(xy, 90, axis=0)` of xy (N, 2), N >= 2, to the bit, for a tenth
    of the time (the tracker asks a few times a frame; numpy's general path costs ~70 us a call): one sort,
    then numpy's own linear interpolation (`_lerp`: the index (n - 1) q, its fraction a Python float, so
    the arithmetic stays in the array's float type, from the upper neighbour when the fraction is >= 0.5)."""
    s = np.sort(xy if xy.dtype.kind == "f" else xy.astype(np.float64), axis=0)
    n = len(s)
    out = []
    for q in (0.1, 0.9):
        v = (n - 1) * q
        i = math.floor(v)
        g = v - i
        a, b = s[i], s[min(i + 1, n - 1)]
        d = b - a
        out.append(b - d * (1 - g) if g >= 0.5 else a + d * g)
    return out[0], out[1]


def frame_state(has_pose: bool, measured: bool, n_inliers: int, spread: float, cfg: StateConfig = StateConfig()) -> str:
    """State of one frame: LOST without a pose, LIMITED when predicted or weakly measured, else TRACKED."""
    if not has_pose:
        return LOST
    if not measured or n_inliers < cfg.min_inliers or spread < cfg.min_spread:
        return LIMITED
    return TRACKED


def write_states(path: str | Path, rows) -> None:
    """CSV `frame,state,inliers,rms_px` (one row per frame; rms_px empty without a measurement).

    rows : iterable of objects with `.state`, `.n_inliers`, `.reproj_err` (track.tracker.FramePose).
    """
    lines = ["frame,state,inliers,rms_px"]
    for i, fp in enumerate(rows):
        rms = "" if not np.isfinite(fp.reproj_err) else f"{fp.reproj_err:.3f}"
        lines.append(f"{i},{fp.state},{int(fp.n_inliers)},{rms}")
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def read_states(path: str | Path) -> list[tuple[int, str, int, float]]:
    """Rows (frame, state, inliers, rms_px (nan when empty)) of a states CSV."""
    out = []
    for line in Path(path).read_text().splitlines()[1:]:
        f, s, n, r = line.split(",")
        out.append((int(f), s, int(n), float(r) if r else float("nan")))
    return out


def summarise(states: list[str]) -> dict:
    """Counts of each state and the longest run of LOST frames."""
    out = {s: states.count(s) for s in STATES}
    run = best = 0
    for s in states:
        run = run + 1 if s == LOST else 0
        best = max(best, run)
    out["longest_lost_run"] = best
    return out


def summary_line(states: list[str]) -> str:
    """`TRACKED 85 (94.4 %), LIMITED 3, LOST 2 (longest run 2)`."""
    c = summarise(states)
    n = max(len(states), 1)
    return f"TRACKED {c[TRACKED]} ({100 * c[TRACKED] / n:.1f} %), LIMITED {c[LIMITED]}, LOST {c[LOST]}" + (
        f" (longest run {c['longest_lost_run']})" if c[LOST] else ""
    )
