"""Image retrieval for matching large photo sets: which photos to match with which, in O(n k) pairs.

Nothing is downloaded: COLMAP's visual index (a k-means vocabulary with Hamming embedding, pycolmap's
`VisualIndex`) is trained on a sample of the set's own SIFT descriptors, then every photo is queried
against all the others for its `k` most similar ones. When the capture order is known (EXIF capture times,
or file names whose order the retrieval itself confirms), the photos within a window along that order are
added: a walk-through's neighbours always overlap, even where retrieval ranks them low.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..atomic import scratch_dir
from . import colmap_adapter as colmap

log = logging.getLogger(__name__)

SAMPLE_DESCRIPTORS = 40_000
"""Most descriptors the vocabulary is trained on (a random sample, seeded): k-means on 100k descriptors
into 2k words took longer than matching the pairs it chose, for no better pairs on a few hundred photos."""
DESCRIPTORS_PER_WORD = 50
"""Training descriptors per visual word (k-means wants about 40 or more)."""
WORDS_RANGE = (256, 1024)
TRAINING_THREADS = 1
"""The visual index is trained on one thread, and queried on one thread a process (`colmap_adapter.
vocab_tree_neighbours`): on threads the same photos got other pairs from run to run (9 of the 100-photo
scaling room's 856), and so other models, and the same index file queried twice gave two neighbour lists."""
ORDER_NEIGHBOURS = 5
"""Retrieval neighbours that count when checking whether consecutive file names are consecutive photos."""


def sample_descriptors(
    descriptors: dict[str, np.ndarray], max_total: int = SAMPLE_DESCRIPTORS, seed: int = 0
) -> np.ndarray:
    """(M, 128) uint8: the same random fraction of every image's (N_i, 128) descriptors, M about max_total."""
    names = sorted(descriptors)
    total = sum(len(descriptors[n]) for n in names)
    rng = np.random.default_rng(seed)
    frac = min(1.0, max_total / max(total, 1))
    parts = []
    for n in names:
        d = descriptors[n]
        k = int(round(frac * len(d)))
        parts.append(d[np.sort(rng.choice(len(d), k, replace=False))] if k < len(d) else d)
    return np.concatenate(parts) if parts else np.zeros((0, 128), np.uint8)


def num_words(num_descriptors: int) -> int:
    """Vocabulary size for a training sample of `num_descriptors`."""
    lo, hi = WORDS_RANGE
    return int(np.clip(num_descriptors // DESCRIPTORS_PER_WORD, lo, hi))


def retrieval_neighbours(
    database_path: Path, work_dir: Path, num_neighbours: int, seed: int = 0
) -> dict[str, list[str]]:
    """{name: its `num_neighbours` most similar photos, best first}, with a vocabulary trained on this set.

    work_dir : where the vocabulary lives while it is used (a temporary folder inside, removed after).
    """
    feats = colmap.read_features(database_path)
    sample = sample_descriptors({n: d for n, (_, d) in feats.items()}, seed=seed)
    del feats
    words = num_words(len(sample))
    log.info("vocabulary of %d words from %d descriptors", words, len(sample))
    with scratch_dir(work_dir, "vocab") as tmp:
        tree = tmp / "vocab_tree.bin"
        colmap.build_vocab_tree(sample, tree, words, TRAINING_THREADS, seed=seed)
        return colmap.vocab_tree_neighbours(database_path, tree, num_neighbours)


def exif_capture_times(photos_dir: Path, names: list[str]) -> dict[str, str] | None:
    """{name: EXIF DateTimeOriginal (or DateTime) with sub-seconds} when every photo has a distinct one, else None."""
    from PIL import Image

    out = {}
    for n in names:
        try:
            with Image.open(Path(photos_dir) / n) as im:
                exif = im.getexif()
                sub = exif.get_ifd(0x8769)
                t = sub.get(0x9003) or exif.get(0x0132)
                if not t:
                    return None
                out[n] = f"{t}.{str(sub.get(0x9291) or '').strip():0>3}"
        except OSError:
            return None
    return out if len(set(out.values())) == len(out) else None


def capture_order(
    names: list[str], neighbours: dict[str, list[str]], photos_dir: Path | None
) -> tuple[list[str] | None, str]:
    """The photos' capture order and where it comes from ("exif", "names"), or (None, "none").

    EXIF times give the order when every photo has a distinct one; otherwise the file-name order counts
    only when retrieval confirms it: consecutive names are among each other's ORDER_NEIGHBOURS best
    neighbours (`order_agreement`) at least halfway between what a random order gives and always.
    """
    times = exif_capture_times(photos_dir, names) if photos_dir is not None and Path(photos_dir).is_dir() else None
    if times is not None:
        return sorted(names, key=lambda n: (times[n], n)), "exif"
    by_name = sorted(names)
    top = {n: nb[:ORDER_NEIGHBOURS] for n, nb in neighbours.items()}
    k = min(ORDER_NEIGHBOURS, max(len(names) - 1, 1))
    chance = 1.0 - (1.0 - k / max(len(names) - 1, 1)) ** 2  # a random pair is a neighbour one way or the other
    if len(names) > 2 and order_agreement(by_name, top) >= chance + (1.0 - chance) / 2:
        return by_name, "names"
    return None, "none"


def order_agreement(order: list[str], neighbours: dict[str, list[str]]) -> float:
    """Fraction of consecutive photos in `order` of which one is among the other's retrieval neighbours."""
    if len(order) < 2:
        return 0.0
    hits = sum(b in neighbours.get(a, ()) or a in neighbours.get(b, ()) for a, b in zip(order, order[1:]))
    return hits / (len(order) - 1)


def retrieval_pairs(
    neighbours: dict[str, list[str]], order: list[str] | None = None, window: int = 10
) -> list[tuple[str, str]]:
    """Unordered pairs (each once, sorted): every photo with its retrieval neighbours, plus the `window`
    next photos along `order` when a capture order is known."""
    pairs = {tuple(sorted((a, b))) for a, nb in neighbours.items() for b in nb if a != b}
    if order is not None:
        for i, a in enumerate(order):
            for b in order[i + 1 : i + 1 + window]:
                pairs.add(tuple(sorted((a, b))))
    return sorted(pairs)
