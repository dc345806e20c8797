"""`run_sfm`: the SfM stages chained with skip/resume (import, cameras, features, matching, verification, mapping).

Each stage is skipped when the workspace holds its result for the same config and inputs. Once a
stage reruns, every later stage reruns too (they read the database it rewrote).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..atomic import remove, write_json
from ..workspace import Workspace
from .align import AlignConfig, AlignResult, run_alignment
from .cameras import CameraInitConfig, run_camera_init
from .features import FeatureConfig, run_features
from .images import ImportConfig, run_image_import
from .mapping import MappingConfig, run_mapping
from .matching import MatchingConfig, run_matching
from .verification import VerificationConfig, run_verification

log = logging.getLogger(__name__)

STAGES = ("image_import", "camera_init", "features", "matching", "verification", "mapping", "alignment")


@dataclass(frozen=True)
class SfmConfig:
    """Options of `occlusar reconstruct`'s SfM part (the CLI options map onto these)."""

    photos_dir: str
    max_image_size: int = 1600
    """Longer side of the working copies in pixels (0: full size)."""
    camera_model: str = "SIMPLE_RADIAL"
    camera_mode: str = "auto"
    intrinsics: tuple[float, float, float, float] | None = None
    """Known fx, fy, cx, cy (original photo pixels); the mapper then keeps the focal length fixed."""
    matcher: str = "auto"
    max_num_features: int = 8192
    mapping: MappingConfig = field(default_factory=MappingConfig)
    num_threads: int = -1
    seed: int = 0
    align_to: str | None = None
    """Reference camera centres (see sfm/align.py): the model is moved into that frame after mapping."""


@dataclass(frozen=True)
class SfmResult:
    sparse_dir: Path
    num_photos: int
    skipped_files: tuple[tuple[str, str], ...]
    """(file, reason) of files in the photo folder that were not imported."""
    mapping: dict
    """Mapping stats: num_registered, registered, num_points, mean_reprojection_error_px, others, unregistered."""
    stage_times: dict
    """{stage: seconds} of this run (0.0 where skipped)."""
    skipped_stages: tuple[str, ...]
    matcher: str
    num_cameras: int
    report_path: Path
    alignment: AlignResult | None = None


def run_sfm(ws: Workspace, cfg: SfmConfig, force: bool = False) -> SfmResult:
    """Run (or resume) SfM on `cfg.photos_dir` in `ws`; the largest model ends in `ws.sparse_dir`."""
    times, skipped = {}, []
    _remove_stale_temporaries(ws)

    def note(stage: str, result) -> bool:
        if result.skipped_stage:
            skipped.append(stage)
            times[stage] = 0.0
        else:
            times[stage] = ws.stage(stage).wall_s
        return not result.skipped_stage

    imported = run_image_import(ws, ImportConfig(cfg.photos_dir, cfg.max_image_size), force=force)
    force |= note("image_import", imported)
    cameras = run_camera_init(ws, CameraInitConfig(cfg.camera_model, cfg.camera_mode, cfg.intrinsics), imported, force=force)
    force |= note("camera_init", cameras)
    features = run_features(ws, FeatureConfig(cfg.max_num_features, cfg.num_threads), cameras, force=force)
    force |= note("features", features)
    matching = run_matching(ws, MatchingConfig(cfg.matcher, num_threads=cfg.num_threads), features, force=force)
    force |= note("matching", matching)
    verification = run_verification(ws, VerificationConfig(seed=cfg.seed, num_threads=cfg.num_threads), matching,
                                    sorted(features.keypoints), force=force)
    force |= note("verification", verification)
    mapping_cfg = replace(cfg.mapping, refine_focal_length=False) if cfg.intrinsics else cfg.mapping
    mapping = run_mapping(ws, mapping_cfg, features.keypoints, verification.neighbours, force=force)
    force |= note("mapping", mapping)
    alignment = None
    if cfg.align_to:
        alignment = run_alignment(ws, AlignConfig(str(Path(cfg.align_to).resolve())), force=force)
        note("alignment", alignment)
    elif ws.stage("alignment") is not None:
        ws.invalidate(["alignment"])  # the model of this run is in SfM's own frame again
    result = SfmResult(ws.sparse_dir, len(imported.images), imported.skipped, mapping.stats, times, tuple(skipped),
                       matching.matcher, len(cameras.groups), ws.sfm_report_path, alignment)
    write_json(ws.sfm_report_path, {"photos": result.num_photos, "skipped_files": [list(s) for s in imported.skipped],
                                    "matcher": result.matcher, "cameras": result.num_cameras,
                                    "verified_pairs": verification.num_verified_pairs,
                                    "mapping": mapping.stats, "stage_times_s": times})
    return result


def _remove_stale_temporaries(ws: Workspace) -> None:
    """Delete `.tmp-*` leftovers of a killed run (one run per workspace at a time)."""
    for p in ws.root.glob(".tmp-*"):
        log.debug("removing leftover %s", p.name)
        remove(p)
