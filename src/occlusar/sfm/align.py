"""Alignment stage: move the SfM model into a reference frame given by known camera centres.

Like COLMAP's `model_aligner`: the similarity (scale, rotation, translation) that best maps the
reconstructed camera centres onto reference centres (Umeyama, least squares) is applied to every camera
and point of `ws.sparse_dir`. The model then has metric scale and the reference's axes, so virtual
objects modelled in that frame (e.g. the synthetic truth's `virtual/*.obj`) land where they belong, and
every later stage (depth, mesh, tracking) works in that frame.

Reference files: JSON `{photo name: 4x4 world_from_cam}` (the generator's `truth/photos_world_from_cam.json`)
or text lines `name x y z` (COLMAP's reference-images format: camera centres).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError, StageFailed
from ..geometry import umeyama
from ..workspace import Workspace, fingerprint_files
from . import colmap_adapter as colmap

log = logging.getLogger(__name__)

STAGE = "alignment"


@dataclass(frozen=True)
class AlignConfig:
    reference: str
    """Path of the reference camera centres (JSON world_from_cam per photo, or `name x y z` lines)."""
    min_images: int = 3


@dataclass(frozen=True)
class AlignResult:
    num_used: int
    scale: float
    rmse: float
    """RMS distance (reference units) between aligned and reference centres."""
    skipped_stage: bool = False


def read_reference_centres(path: str | Path) -> dict[str, np.ndarray]:
    """Reference camera centres {photo name: (3,)} from JSON world_from_cam or `name x y z` text."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise InputError(f"cannot read reference file {path}: {e.strerror}") from e
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
            return {Path(k).name: np.asarray(v, float).reshape(4, 4)[:3, 3] for k, v in data.items()}
        except (ValueError, TypeError) as e:
            raise InputError(f"{path}: expected JSON {{photo name: 4x4 world_from_cam}} ({e})") from e
    out = {}
    for ln, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) != 4:
            raise InputError(f"{path}:{ln}: expected 'name x y z'")
        try:
            out[Path(parts[0]).name] = np.array([float(v) for v in parts[1:]])
        except ValueError as e:
            raise InputError(f"{path}:{ln}: expected 'name x y z' ({e})") from e
    return out


def similarity_to_reference(model_centres: dict[str, np.ndarray], reference: dict[str, np.ndarray],
                            min_images: int = 3) -> tuple[float, np.ndarray, np.ndarray, float, int]:
    """(s, R, t, rmse, n) with reference ≈ s R model + t over the photos present in both (pure function)."""
    names = sorted(set(model_centres) & set(reference))
    if len(names) < min_images:
        raise StageFailed(f"alignment needs at least {min_images} registered photos with a reference centre; "
                          f"found {len(names)}")
    src = np.array([model_centres[n] for n in names])
    dst = np.array([reference[n] for n in names])
    s, R, t = umeyama(src, dst)
    rmse = float(np.sqrt(np.mean(np.sum((s * src @ R.T + t - dst) ** 2, axis=1))))
    return s, R, t, rmse, len(names)


def run_alignment(ws: Workspace, cfg: AlignConfig, force: bool = False) -> AlignResult:
    """Align ws.sparse_dir to the reference centres in place (written to a temporary, then renamed)."""
    ref_path = Path(cfg.reference)
    inputs = {"mapping": ws.stage("mapping").fingerprint, "reference": fingerprint_files([ref_path])}
    if not force and ws.is_done(STAGE, cfg, inputs):
        st = ws.stage(STAGE).stats
        return AlignResult(st["num_used"], st["scale"], st["rmse"], skipped_stage=True)
    t0 = ws.begin(STAGE, cfg, inputs)
    reference = read_reference_centres(ref_path)
    model = colmap.read_model(ws.sparse_dir)
    centres = {im.name: im.center for im in model.images.values()}
    try:
        s, R, t, rmse, n = similarity_to_reference(centres, reference, cfg.min_images)
    except StageFailed as e:
        ws.fail(STAGE, t0, str(e))
        raise
    with atomic_path(ws.sparse_dir) as tmp:
        colmap.transform_model(ws.sparse_dir, tmp, s, R, t)
    log.info("aligned %d photos to %s: scale %.4g, centre RMSE %.3g", n, ref_path.name, s, rmse)
    ws.finish(STAGE, t0, {"sparse": ws.sparse_dir}, {"num_used": n, "scale": s, "rmse": rmse})
    return AlignResult(n, s, rmse)
