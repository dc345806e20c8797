"""Stage `undistort`: the registered images as PINHOLE images plus their model, in WORKSPACE/dense/."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from ..atomic import atomic_path
from ..errors import InputError, StageFailed
from ..sfm import colmap_adapter
from ..workspace import Workspace

log = logging.getLogger(__name__)

STAGE = "undistort"
UPSTREAM = "mapping"


@dataclass(frozen=True)
class UndistortResult:
    """dense_dir: the COLMAP dense folder; num_images: undistorted images."""

    dense_dir: Path
    num_images: int
    skipped: bool


def upstream_fingerprint(ws: Workspace) -> str:
    """Fingerprint of the SfM result this stage reads (mapping [+ alignment], else the sparse files).

    The alignment stage rewrites sparse/ in another frame, so it is part of the identity when it ran.
    """
    rec = ws.stage(UPSTREAM)
    if rec is not None and rec.status == "done":
        aligned = ws.stage("alignment")
        if aligned is not None and aligned.status == "done":
            return rec.fingerprint + "+" + aligned.fingerprint
        return rec.fingerprint
    from ..workspace import fingerprint_files

    files = [p for p in ws.sparse_dir.glob("*.bin")]
    if not files:
        raise InputError(f"no sparse model in {ws.sparse_dir}: run the SfM stages first")
    return fingerprint_files(files)


def run_undistort(ws: Workspace, cfg=None, force: bool = False) -> UndistortResult:
    """Undistort the registered images of ws.sparse_dir into ws.dense_dir (PINHOLE; same world frame)."""
    cfg = cfg or {}
    inputs = {UPSTREAM: upstream_fingerprint(ws)}
    if not force and ws.is_done(STAGE, cfg, inputs):
        return UndistortResult(ws.dense_dir, int(ws.stage(STAGE).stats["num_images"]), True)
    t0 = ws.begin(STAGE, cfg, inputs)
    try:
        with atomic_path(ws.dense_dir) as tmp, colmap_adapter.colmap_log(ws.log_file(STAGE)):
            colmap_adapter.undistort_images(ws.sparse_dir, ws.images_dir, tmp)
            n = len(list((tmp / "images").iterdir()))
    except Exception as e:  # pycolmap raises RuntimeError with its own message
        ws.fail(STAGE, t0, str(e))
        raise StageFailed(f"undistortion failed: {e}") from e
    if n == 0:
        ws.fail(STAGE, t0, "no images undistorted")
        raise StageFailed("undistortion wrote no images (is the sparse model empty?)")
    ws.finish(STAGE, t0, outputs={"dense": ws.dense_dir, "images": ws.dense_images_dir,
                                  "sparse": ws.dense_sparse_dir}, stats={"num_images": n})
    log.info("undistorted %d images into %s", n, ws.dense_dir)
    return UndistortResult(ws.dense_dir, n, False)
