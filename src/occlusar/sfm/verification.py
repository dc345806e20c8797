"""Geometric verification stage: keep the matches of each pair consistent with one two-view geometry.

COLMAP fits an essential (calibrated), fundamental or homography matrix with RANSAC per matched pair;
pairs with fewer than `min_num_inliers` inliers are dropped and cannot link their photos.
"""

from __future__ import annotations

import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

from ..atomic import atomic_path
from ..workspace import Workspace
from . import colmap_adapter as colmap
from .matching import MatchingResult

log = logging.getLogger(__name__)

STAGE = "verification"
UPSTREAM = ("matching",)


@dataclass(frozen=True)
class VerificationConfig:
    """Options of the geometric verification stage."""

    min_num_inliers: int = 15
    """Fewest RANSAC inliers for a pair to count as verified."""
    seed: int = 0
    num_threads: int = -1


@dataclass(frozen=True)
class VerificationResult:
    database_path: Path
    num_verified_pairs: int
    neighbours: dict  # {image name: number of verified partner photos}
    skipped: bool = False


def neighbour_counts(names: list[str], pairs: list[tuple[str, str, int]]) -> dict[str, int]:
    """Number of verified partners of every photo (0 for photos no pair links)."""
    out = {n: 0 for n in names}
    for a, b, _ in pairs:
        out[a] = out.get(a, 0) + 1
        out[b] = out.get(b, 0) + 1
    return out


def run_verification(
    ws: Workspace, cfg: VerificationConfig, matching: MatchingResult, names: list[str], force: bool = False
) -> VerificationResult:
    """Verify every matched pair of the database (in a copy renamed into place)."""
    with ws.run_stage(STAGE, cfg, upstream=UPSTREAM, force=force) as st:
        if st.skipped:
            s = st.record.stats
            return VerificationResult(ws.database_path, s["verified_pairs"], s["neighbours"], skipped=True)
        with atomic_path(ws.database_path) as tmp, colmap.colmap_log(ws.log_file(STAGE)):
            shutil.copy2(ws.database_path, tmp)
            colmap.verify_matches(tmp, cfg.min_num_inliers, cfg.num_threads, cfg.seed)
            pairs = colmap.verified_pairs(tmp)
        neighbours = neighbour_counts(names, pairs)
        lonely = sorted(n for n, k in neighbours.items() if k == 0)
        if lonely:
            log.warning("%d photos share no verified matches with any other: %s", len(lonely), ", ".join(lonely))
        st.outputs = {"database": ws.database_path}
        st.stats = {"verified_pairs": len(pairs), "neighbours": neighbours}
    return VerificationResult(ws.database_path, len(pairs), neighbours)
