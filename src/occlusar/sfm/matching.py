"""Matching stage: SIFT descriptor matching between image pairs (no geometry yet; see verification.py).

Small sets are matched exhaustively. Large sets are matched by retrieval (sfm/retrieval.py: a vocabulary
trained on the set's own SIFT descriptors gives each photo its `num_neighbours` most similar ones, plus a
window along the capture order when EXIF times or the file names give one): O(n k) pairs instead of
O(n^2), whatever order the photos come in. `sequential` matches by file name order: each photo with its
`window` next neighbours, plus photos 2, 4, 8, ... apart (loop closures along the capture path), with the
order taken as cyclic so that a ring of photos closes. `video` (what auto picks for a video's keyframes)
matches each keyframe with its `window` next ones along the video (not cyclic), plus, beyond a window's
reach, its retrieval neighbours: the places the camera comes back to (loop closures); up to 2 windows + 1
keyframes, every pair.
"""

from __future__ import annotations

import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

from ..atomic import atomic_path
from ..errors import InputError
from ..workspace import Workspace
from . import colmap_adapter as colmap
from . import retrieval
from .features import FeatureResult

log = logging.getLogger(__name__)

STAGE = "matching"
UPSTREAM = ("features",)
MATCHERS = ("auto", "exhaustive", "sequential", "retrieval", "video")
EXHAUSTIVE_MAX_IMAGES = 120  # 7140 pairs; beyond this "auto" switches to retrieval


@dataclass(frozen=True)
class MatchingConfig:
    """Options of the matching stage."""

    matcher: str = "auto"
    """auto (a video's keyframes: video; photos: exhaustive up to 120, else retrieval), exhaustive,
    sequential, retrieval or video."""
    window: int = 10
    """Sequential: neighbours matched on each side; retrieval: the same along a known capture order."""
    num_neighbours: int = 15
    """Retrieval: most similar photos matched with each photo."""
    num_threads: int = -1
    """Processes matching at once, each on one thread (-1: one per core): the same matches every run
    (`colmap_adapter.match_features`)."""


@dataclass(frozen=True)
class MatchingResult:
    database_path: Path
    matcher: str
    num_pairs: int
    skipped: bool = False


def choose_matcher(matcher: str, num_images: int, video: bool = False) -> str:
    """The matcher actually used for `num_images` photos (`video`: a video's keyframes, in video order)."""
    if matcher not in MATCHERS:
        raise InputError(f"unknown matcher {matcher!r}; choose one of {', '.join(MATCHERS)}")
    if matcher == "auto":
        if video:
            return "video"
        return "exhaustive" if num_images <= EXHAUSTIVE_MAX_IMAGES else "retrieval"
    return matcher


def video_pairs(names: list[str], window: int, neighbours: dict[str, list[str]] | None) -> list[tuple[str, str]]:
    """Pairs of a video's keyframes `names` (in video order): the `window` next ones of each, plus each
    keyframe's retrieval `neighbours` (None when the window already reaches every pair). Each once, sorted."""
    pairs = set(sequential_pairs(names, window, cyclic=False, powers=False))
    for a, nb in (neighbours or {}).items():
        pairs.update(tuple(sorted((a, b))) for b in nb if b != a)
    return sorted(pairs)


def sequential_pairs(
    names: list[str], window: int = 10, cyclic: bool = True, powers: bool = True
) -> list[tuple[str, str]]:
    """Pairs of a sequence: neighbours within `window`, plus offsets 2^k (k >= 0) beyond it (`powers`).

    names : photos in capture order. cyclic: offsets wrap around (a closed ring of photos).
    Each unordered pair appears once.
    """
    n = len(names)
    offsets = set(range(1, window + 1))
    k = 1
    while powers and k < n:
        offsets.add(k)
        k *= 2
    pairs = set()
    for i in range(n):
        for d in offsets:
            j = i + d
            if j >= n:
                if not cyclic:
                    continue
                j %= n
            if j != i:
                pairs.add((min(i, j), max(i, j)))
    return [(names[i], names[j]) for i, j in sorted(pairs)]


def run_matching(ws: Workspace, cfg: MatchingConfig, features: FeatureResult, force: bool = False) -> MatchingResult:
    """Match features of the photo pairs chosen by `cfg.matcher`, in a copy of the database renamed into place."""
    names = sorted(features.keypoints)  # a video's keyframes are named by frame index: video order
    matcher = choose_matcher(cfg.matcher, len(names), video=ws.source.get("kind") == "video")
    with ws.run_stage(STAGE, cfg, upstream=UPSTREAM, force=force) as st:
        if st.skipped:
            s = st.record.stats
            return MatchingResult(ws.database_path, s["matcher"], s["pairs"], skipped=True)
        extra = {}
        if matcher == "exhaustive":
            num_pairs, pairs_path = len(names) * (len(names) - 1) // 2, None
        else:
            if matcher == "retrieval":
                with colmap.colmap_log(ws.log_file(STAGE)):
                    pairs, extra = _retrieval_pairs(ws, cfg, names)
            elif matcher == "video":
                with colmap.colmap_log(ws.log_file(STAGE)):
                    pairs, extra = _video_pairs(ws, cfg, names)
            else:
                pairs = sequential_pairs(names, cfg.window)
            with atomic_path(ws.pairs_path) as tmp:
                tmp.write_text("".join(f"{a} {b}\n" for a, b in pairs))
            num_pairs, pairs_path = len(pairs), ws.pairs_path
        log.info("matching %d pairs (%s)", num_pairs, matcher)
        with atomic_path(ws.database_path) as tmp, colmap.colmap_log(ws.log_file(STAGE)):
            shutil.copy2(ws.database_path, tmp)
            colmap.match_features(tmp, pairs_path, cfg.num_threads)
        st.outputs = {"database": ws.database_path} | ({"pairs": ws.pairs_path} if pairs_path else {})
        st.stats = {"matcher": matcher, "pairs": num_pairs} | extra
    return MatchingResult(ws.database_path, matcher, num_pairs)


def _video_pairs(ws: Workspace, cfg: MatchingConfig, names: list[str]) -> tuple[list[tuple[str, str]], dict]:
    """Pairs along the video plus retrieval neighbours for loop closure, and stats. Up to 2 windows + 1
    keyframes every pair is matched: that costs less than training the vocabulary (a few seconds)."""
    if len(names) <= 2 * cfg.window + 1:
        return video_pairs(names, len(names), None), {"num_neighbours": 0}
    k = min(cfg.num_neighbours, len(names) - 1)
    neighbours = retrieval.retrieval_neighbours(ws.database_path, ws.root, k)
    pairs = video_pairs(names, cfg.window, neighbours)
    log.info(
        "video: %d keyframes, window %d, %d retrieval neighbours each: %d pairs", len(names), cfg.window, k, len(pairs)
    )
    return pairs, {"num_neighbours": k}


def _retrieval_pairs(ws: Workspace, cfg: MatchingConfig, names: list[str]) -> tuple[list[tuple[str, str]], dict]:
    """Retrieval pairs of the workspace's photos and stats on how they were chosen."""
    k = min(cfg.num_neighbours, len(names) - 1)
    neighbours = retrieval.retrieval_neighbours(ws.database_path, ws.root, k)
    photos = ws.source.get("path")
    order, source = retrieval.capture_order(names, neighbours, Path(photos) if photos else None)
    log.info("retrieval: %d neighbours per photo; capture order from %s", k, source)
    pairs = retrieval.retrieval_pairs(neighbours, order, cfg.window)
    return pairs, {"num_neighbours": k, "capture_order": source}
