"""Stage `undistort`: the registered images as PINHOLE images plus their model, in WORKSPACE/dense/."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from ..atomic import atomic_path
from ..errors import InputError, StageFailed
from ..sfm import colmap_adapter
from ..workspace import Workspace, fingerprint_files

log = logging.getLogger(__name__)

STAGE = "undistort"
UPSTREAM = "alignment"
"""The stage whose model this one reads; a workspace built from true cameras has none (its sparse/ files)."""


@dataclass(frozen=True)
class UndistortConfig:
    """Options of the undistort stage (pycolmap's undistortion at the photos' working size)."""

    crop_px: int = 1
    """Where pycolmap's rule would change the frame by at most twice this many px (almost no distortion),
    the frames are cropped by this many px on each side instead, so the images are not resampled between
    their pixels (colmap_adapter.whole_pixel_crop); 0 = pycolmap's rule always."""


@dataclass(frozen=True)
class UndistortResult:
    """dense_dir: the COLMAP dense folder; num_images: undistorted images."""

    dense_dir: Path
    num_images: int
    skipped: bool


MODEL_FILES = ("cameras.bin", "images.bin", "points3D.bin")


def model_files_fingerprint(ws: Workspace) -> str:
    """Fingerprint of the model files of a workspace built without SfM stages (from true cameras)."""
    files = [ws.sparse_dir / n for n in MODEL_FILES]
    if not all(f.is_file() for f in files):
        raise InputError(f"no sparse model in {ws.sparse_dir}: run the SfM stages first")
    return fingerprint_files(files)


def upstream_fingerprint(ws: Workspace) -> str:
    """Fingerprint of the model this stage reads (recorded as its input "model"): the alignment stage's
    record (which chains mapping's), or for a workspace built without SfM stages the files of its model."""
    if ws.stage(UPSTREAM) is not None:
        return ws.require(UPSTREAM, f"the {STAGE} stage").fingerprint
    return model_files_fingerprint(ws)


def run_undistort(ws: Workspace, cfg: UndistortConfig = UndistortConfig(), force: bool = False) -> UndistortResult:
    """Undistort the registered images of the scene-frame model into ws.dense_dir (PINHOLE; same frame)."""
    has_sfm = ws.stage(UPSTREAM) is not None
    upstream = {"model": UPSTREAM} if has_sfm else {}
    inputs = {} if has_sfm else {"model": model_files_fingerprint(ws)}
    model_dir = ws.scene_model_dir
    with ws.run_stage(STAGE, cfg, inputs, force=force, upstream=upstream) as st:
        if st.skipped:
            return UndistortResult(ws.dense_dir, int(st.record.stats["num_images"]), True)
        try:
            with atomic_path(ws.dense_dir) as tmp, colmap_adapter.colmap_log(ws.log_file(STAGE)):
                colmap_adapter.undistort_images(model_dir, ws.images_dir, tmp, crop_px=cfg.crop_px)
                n = len(list((tmp / "images").iterdir()))
        except RuntimeError as e:  # pycolmap raises RuntimeError with its own message
            raise StageFailed(f"undistortion failed: {e}") from e
        if n == 0:
            raise StageFailed("undistortion wrote no images (is the sparse model empty?)")
        st.outputs = {"dense": ws.dense_dir, "images": ws.dense_images_dir, "sparse": ws.dense_sparse_dir}
        st.stats = {"num_images": n}
    log.info("undistorted %d images into %s", n, ws.dense_dir)
    return UndistortResult(ws.dense_dir, n, False)
