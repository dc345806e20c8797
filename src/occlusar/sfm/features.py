"""Feature extraction stage: SIFT keypoints and descriptors of every working copy (OpenCV or pycolmap, CPU).

`extractor`: opencv (sfm/sift.py, about a quarter of COLMAP's CPU time per photo; the photos of a camera group
are added to the database as COLMAP's image reader adds them, then their features), colmap (pycolmap's own
extraction, one multi-threaded call per camera group) or auto (the default): opencv for a camera group whose
working copies have at least OPENCV_FROM_PIXELS pixels, colmap below. On large photos both register the same
and OpenCV's saves most of the SfM's CPU time; on small ones COLMAP's (VLFeat) descriptors verify more matches
and the time saved is small (figures in docs/benchmarks.md).

The database is built under a temporary name and renamed onto `ws.database_path` when complete.

Two ways, one result: one multi-threaded pycolmap call per camera group, or (on a Dask executor, or for sets
of more than LOCAL_CHUNKED_FROM photos) one task per chunk of photos, each extracting into its own database
WORKSPACE/features_chunks/<chunk>.db. The main database then gets its cameras, rigs, frames and images from
pycolmap's image reader, as the single call makes them, and every image's keypoints and descriptors copied
from its chunk byte for byte; SIFT of an image depends on that image alone, so the database equals the single
call's after the renumbering by name. A killed run keeps the finished chunks (named by their photos and
options) and its rerun extracts only the others; the chunks go once the database is complete.
"""

from __future__ import annotations

import logging
import os
import shutil
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from ..atomic import atomic_path
from ..console import progress
from ..errors import StageFailed
from ..executors import Executor
from ..workspace import Workspace, config_dict, digest
from . import colmap_adapter as colmap
from . import sift
from .cameras import CameraInitResult

log = logging.getLogger(__name__)

STAGE = "features"
UPSTREAM = {"cameras": "camera_init"}

CHUNK_IMAGES = 10
"""Photos per chunk task on Dask."""
LOCAL_CHUNK_IMAGES = 50
"""Photos per chunk in this process (a pycolmap call costs 0.3-1.1 CPU-s beside its photos' SIFT: Sceaux,
2 calls against 1)."""
LOCAL_CHUNKED_FROM = 200
"""Photos from which a local run extracts chunk by chunk too (in this process: its resume keeps finished chunks)."""
_ONE_AT_A_TIME = threading.Lock()
"""One chunk at a time per worker process: each uses all its cores, and COLMAP's log redirection is per process."""


@dataclass(frozen=True)
class FeatureConfig:
    """Options of the feature extraction stage."""

    max_num_features: int = 8192
    """Most SIFT features kept per image."""
    num_threads: int = -1
    extractor: str = "auto"
    """auto | opencv | colmap (see the module docstring)."""

    def __post_init__(self):
        if self.extractor not in EXTRACTORS:
            raise ValueError(f"extractor must be one of {EXTRACTORS}")


EXTRACTORS = ("auto", "opencv", "colmap")
OPENCV_FROM_PIXELS = 1_000_000
"""auto: camera groups with working copies of at least this many pixels get OpenCV's SIFT."""


def extractor_for(cfg: FeatureConfig, width: int, height: int) -> str:
    """The extractor (opencv | colmap) of a camera group with `width` x `height` working copies."""
    if cfg.extractor != "auto":
        return cfg.extractor
    return "opencv" if width * height >= OPENCV_FROM_PIXELS else "colmap"


@dataclass(frozen=True)
class FeatureResult:
    database_path: Path
    keypoints: dict  # {image name: number of SIFT keypoints}
    skipped: bool = False


@dataclass(frozen=True)
class Chunk:
    """Photos of one camera group extracted by one task."""

    name: str
    images: tuple[str, ...]
    model: str
    params: tuple[float, ...] | None
    extractor: str


def chunks(cameras: CameraInitResult, cfg: FeatureConfig, upstream: str, size: int = CHUNK_IMAGES) -> list[Chunk]:
    """The camera groups cut into chunks of at most `size` photos; a chunk's name says what it holds."""
    out = []
    for gi, g in enumerate(cameras.groups):
        params = tuple(g.params) if g.prior_focal else None
        for ci in range(0, len(g.images), size):
            images = tuple(g.images[ci : ci + size])
            key = digest(
                {"images": images, "model": g.model, "params": params, "upstream": upstream, "config": config_dict(cfg)}
            )[:16]
            extractor = extractor_for(cfg, g.width, g.height)
            out.append(Chunk(f"{gi:03d}-{ci // size:05d}-{key}", images, g.model, params, extractor))
    return out


def chunks_dir(ws: Workspace) -> Path:
    """Folder of the per-chunk databases while the stage runs."""
    return ws.root / "features_chunks"


def _chunk_task(name: str, root: str, chunk: Chunk, cfg: FeatureConfig) -> dict:
    """Extract one chunk into chunks_dir/<name>.db (for an executor's worker, which sees the workspace)."""
    ws = Workspace(root)
    path = chunks_dir(ws) / f"{name}.db"
    path.parent.mkdir(parents=True, exist_ok=True)
    with _ONE_AT_A_TIME, atomic_path(path) as tmp, colmap.colmap_log(ws.log_file(STAGE)):
        extract(tmp, ws.images_dir, list(chunk.images), chunk.model, chunk.params, cfg, chunk.extractor)
    return {"chunk": name, "images": len(chunk.images)}


def extract(
    db: Path, images_dir: Path, names: list[str], model: str, params: tuple | None, cfg: FeatureConfig, extractor: str
) -> None:
    """SIFT of the photos `names` of one camera group (`model`, initial `params` or None) into the database
    `db` (made when missing) by `extractor` (opencv | colmap); on opencv the photos are detected
    `cfg.num_threads` at a time (all cores for -1: OpenCV releases the GIL)."""
    prior = list(params) if params is not None else None
    if extractor == "colmap":
        colmap.extract_sift(db, images_dir, names, model, prior, cfg.max_num_features, cfg.num_threads)
        return
    colmap.import_images(db, images_dir, names, model, prior)
    opts = sift.SiftOptions(max_num_features=cfg.max_num_features)
    threads = cfg.num_threads if cfg.num_threads > 0 else (os.cpu_count() or 1)
    with ThreadPoolExecutor(max_workers=max(1, min(threads, len(names)))) as pool:
        found = dict(zip(names, pool.map(lambda n: sift.detect_file(images_dir / n, opts), names)))
    colmap.write_features(db, found)


def chunked(executor: Executor | None, num_images: int) -> bool:
    """Whether the photos are extracted chunk by chunk (see the module docstring)."""
    return (executor is not None and executor.cfg.kind == "dask") or num_images > LOCAL_CHUNKED_FROM


def extract_chunked(
    ws: Workspace,
    db: Path,
    cameras: CameraInitResult,
    cfg: FeatureConfig,
    upstream: str,
    executor: Executor | None,
    chunk_images: int = CHUNK_IMAGES,
) -> int:
    """Build the database `db` from per-chunk extraction; the chunks run on a Dask `executor`, else here one
    after the other. Returns the number of chunks extracted now (finished ones are kept from a killed run)."""
    parts = chunks(cameras, cfg, upstream, chunk_images)
    by_name = {c.name: c for c in parts}
    paths = {c.name: chunks_dir(ws) / f"{c.name}.db" for c in parts}
    todo = [c.name for c in parts if not paths[c.name].is_file()]
    root = str(ws.root)
    if executor is not None and executor.cfg.kind == "dask":
        executor.map(_chunk_task_by_name, todo, (root, by_name, cfg), desc="feature chunks", workspace=ws.root)
    else:
        bar = progress(total=len(todo), desc="feature chunks", unit="chunk")
        for n in todo:
            _chunk_task(n, root, by_name[n], cfg)
            bar.update(1)
        bar.close()
    with colmap.colmap_log(ws.log_file(STAGE)):
        for g in cameras.groups:  # cameras, rigs, frames, images as one call per group makes them
            colmap.import_images(db, ws.images_dir, list(g.images), g.model, list(g.params) if g.prior_focal else None)
    copied = colmap.copy_features(db, [paths[c.name] for c in parts])
    expected = sum(len(g.images) for g in cameras.groups)
    if copied != expected:
        raise StageFailed(
            f"features of {expected - copied} of {expected} photos are missing after merging the "
            f"chunks (unreadable photos? see {ws.log_file(STAGE)})"
        )
    return len(todo)


def _chunk_task_by_name(name: str, root: str, chunks_by_name: dict, cfg: FeatureConfig) -> dict:
    return _chunk_task(name, root, chunks_by_name[name], cfg)


def run_features(
    ws: Workspace,
    cfg: FeatureConfig,
    cameras: CameraInitResult,
    force: bool = False,
    executor: Executor | None = None,
    chunk_images: int | None = None,
) -> FeatureResult:
    """Extract SIFT features of all photos into a fresh `ws.database_path`, one camera per camera group.

    executor : a Dask executor extracts chunks of `chunk_images` photos (default CHUNK_IMAGES) as tasks (see
    the module docstring); chunks here have LOCAL_CHUNK_IMAGES by default. The database is the same either way.
    """
    with ws.run_stage(STAGE, cfg, upstream=UPSTREAM, force=force) as st:
        if st.skipped:
            return FeatureResult(ws.database_path, st.record.stats["keypoints"], skipped=True)
        upstream = st.upstream["cameras"].fingerprint
        num_images = sum(len(g.images) for g in cameras.groups)
        stats = {}
        with atomic_path(ws.database_path) as tmp:
            if chunked(executor, num_images):
                if force:
                    shutil.rmtree(chunks_dir(ws), ignore_errors=True)
                on_dask = executor is not None and executor.cfg.kind == "dask"
                size = chunk_images or (CHUNK_IMAGES if on_dask else LOCAL_CHUNK_IMAGES)
                stats["chunks_extracted"] = extract_chunked(ws, tmp, cameras, cfg, upstream, executor, size)
            else:
                with colmap.colmap_log(ws.log_file(STAGE)):
                    bar = progress(total=num_images, desc="features", unit="img")
                    for g in cameras.groups:
                        params = tuple(g.params) if g.prior_focal else None
                        extractor = extractor_for(cfg, g.width, g.height)
                        extract(tmp, ws.images_dir, list(g.images), g.model, params, cfg, extractor)
                        bar.update(len(g.images))
                    bar.close()
            colmap.number_images_by_name(tmp)
            keypoints = {n: d["keypoints"] for n, d in colmap.database_images(tmp).items()}
        shutil.rmtree(chunks_dir(ws), ignore_errors=True)
        empty = sorted(n for n, k in keypoints.items() if k == 0)
        if empty:
            log.warning("no SIFT features in %d photos: %s", len(empty), ", ".join(empty))
        st.outputs = {"database": ws.database_path}
        stats["extractors"] = [extractor_for(cfg, g.width, g.height) for g in cameras.groups]  # one per group
        st.stats = dict(
            stats, keypoints=keypoints, mean_keypoints=round(sum(keypoints.values()) / max(1, len(keypoints)))
        )
    return FeatureResult(ws.database_path, keypoints)
