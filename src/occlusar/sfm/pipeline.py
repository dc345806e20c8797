"""`run_sfm`: the SfM stages chained with skip/resume (import, cameras, features, matching, verification, mapping,
alignment).

Each stage is skipped when the workspace holds its result for the same config and inputs. Once a
stage reruns, every later stage reruns too (they read the database it rewrote).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..atomic import write_json
from ..camera import Camera
from ..workspace import Workspace
from .align import AlignConfig, AlignResult, run_alignment
from .cameras import CameraInitConfig, run_camera_init
from .features import FeatureConfig, run_features
from .images import ImportConfig, run_image_import
from .keyframes import KeyframeConfig
from .mapping import MappingConfig, run_mapping
from .matching import MatchingConfig, run_matching
from .verification import VerificationConfig, run_verification
from .video_frames import run_keyframes

log = logging.getLogger(__name__)

STAGES = ("image_import", "camera_init", "features", "matching", "verification", "mapping", "alignment")
VIDEO_STAGES = ("keyframes",) + STAGES
"""A video's SfM stages: its keyframes first (sfm/video_frames.py), then the photos' stages on them."""


@dataclass(frozen=True)
class SfmConfig:
    """Options of `occlusar reconstruct`'s SfM part (the CLI options map onto these)."""

    photos_dir: str
    """Folder of photos, or a video file when `keyframes` is set."""
    max_image_size: int = ImportConfig.max_image_size
    """Longer side of the working copies in pixels (0: full size)."""
    camera_model: str = CameraInitConfig.camera_model
    camera_mode: str = CameraInitConfig.camera_mode
    intrinsics: Camera | None = None
    """Known camera of the photos (see CameraInitConfig.intrinsics); the mapper then keeps the focal fixed."""
    matcher: str = MatchingConfig.matcher
    max_num_features: int = FeatureConfig.max_num_features
    extractor: str = FeatureConfig.extractor
    """SIFT by auto, opencv or colmap (sfm/features.py)."""
    mapping: MappingConfig = field(default_factory=MappingConfig)
    num_threads: int = -1
    seed: int = 0
    align_to: str | None = None
    """Reference camera centres (see sfm/align.py): the scene frame is theirs (else SfM's own frame)."""
    frame: str = "auto"
    """Scene frame without a reference: auto (upright, floor z = 0) or none (SfM's own frame)."""
    marker_size: float = 0.0
    """Side in metres of ArUco markers in the scene: the auto frame's scale (0: none)."""
    marker_dict: str = "4x4_50"
    gcp: str | None = None
    """Ground control point positions; with `gcp_pixels` they fix the frame (after `align_to`)."""
    gcp_pixels: str | None = None
    keyframes: KeyframeConfig | None = None
    """Set for a video: its keyframes (sfm/video_frames.py) are the photos, with one camera for all."""
    known_distance: tuple[float, ...] | None = None
    """Two SfM-frame points and their distance in metres (AlignConfig.known_distance): scales any frame."""


def align_config(cfg: SfmConfig) -> AlignConfig:
    """The alignment stage's mode (--align-to wins, then ground control, then --frame: auto | none), with the
    known distance, if any, on top."""
    return replace(_align_mode(cfg), known_distance=cfg.known_distance)


def _align_mode(cfg: SfmConfig) -> AlignConfig:
    if cfg.align_to:
        return AlignConfig("align-to", str(Path(cfg.align_to).resolve()))
    if cfg.gcp or cfg.gcp_pixels:
        return AlignConfig(
            "gcp",
            gcp=str(Path(cfg.gcp).resolve()) if cfg.gcp else None,
            gcp_pixels=str(Path(cfg.gcp_pixels).resolve()) if cfg.gcp_pixels else None,
        )
    if cfg.frame == "auto":
        return AlignConfig("auto", marker_size=cfg.marker_size, marker_dict=cfg.marker_dict)
    return AlignConfig("none")


@dataclass(frozen=True)
class SfmResult:
    sparse_dir: Path
    """The model in the scene frame (the alignment stage's output; mapping's own is ws.sparse_dir)."""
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
    alignment: AlignResult
    keyframes: dict | None = None
    """A video's keyframe record (sfm/video_frames.py: frame index and time of each), None for photos."""


def run_sfm(
    ws: Workspace, cfg: SfmConfig, force: bool = False, executor=None, on_mapping: Callable[[], object] | None = None
) -> SfmResult:
    """Run (or resume) SfM on `cfg.photos_dir` in `ws` under its write lock; the largest model ends in
    `ws.sparse_dir` (SfM's frame) and, moved into the scene frame, in `result.sparse_dir`. A Dask
    `executor` extracts the features in chunks of photos (same database, see sfm/features.py).
    `on_mapping` is called as the mapping stage begins (run or skipped): work to start beside the mapper."""
    with ws.write_lock("reconstruct"):
        return _run_sfm(ws, cfg, force, executor, on_mapping)


def aligned_in_place(ws: Workspace) -> bool:
    """True for a workspace whose alignment stage rewrote mapping's own sparse/ (occlusar before the scene
    frame had its own folder): that model is no longer mapping's, so mapping must run again."""
    rec = ws.stage("alignment")
    return rec is not None and rec.outputs.get("sparse") == "sparse"


def _run_sfm(ws: Workspace, cfg: SfmConfig, force: bool, executor=None, on_mapping=None) -> SfmResult:
    times, skipped = {}, []

    def note(stage: str, result) -> bool:
        if result.skipped:
            skipped.append(stage)
            times[stage] = 0.0
        else:
            times[stage] = ws.stage(stage).wall_s
        return not result.skipped

    photos_dir, camera_mode, keyframes = cfg.photos_dir, cfg.camera_mode, None
    if cfg.keyframes is not None:  # a video: its keyframes are the photos, all from one camera
        keyframes = run_keyframes(ws, Path(cfg.photos_dir), cfg.keyframes, force=force)
        force |= note("keyframes", keyframes)
        photos_dir, camera_mode = str(keyframes.folder), "single" if camera_mode == "auto" else camera_mode
    imported = run_image_import(
        ws, ImportConfig(photos_dir, cfg.max_image_size), force=force, bind=cfg.keyframes is None
    )
    force |= note("image_import", imported)
    cameras = run_camera_init(
        ws, CameraInitConfig(cfg.camera_model, camera_mode, cfg.intrinsics), imported, force=force
    )
    force |= note("camera_init", cameras)
    features = run_features(
        ws, FeatureConfig(cfg.max_num_features, cfg.num_threads, cfg.extractor), cameras, force=force, executor=executor
    )
    force |= note("features", features)
    matching = run_matching(ws, MatchingConfig(cfg.matcher, num_threads=cfg.num_threads), features, force=force)
    force |= note("matching", matching)
    verification = run_verification(
        ws,
        VerificationConfig(seed=cfg.seed, num_threads=cfg.num_threads),
        matching,
        sorted(features.keypoints),
        force=force,
    )
    force |= note("verification", verification)
    mapping_cfg = cfg.mapping
    if cfg.intrinsics:  # known intrinsics stay as given unless the principal point is asked for explicitly
        mapping_cfg = replace(
            mapping_cfg,
            refine_focal_length=False,
            refine_principal_point=(
                "off" if mapping_cfg.refine_principal_point == "auto" else mapping_cfg.refine_principal_point
            ),
            # given distortion terms are not tested against 0
            refine_distortion="on" if mapping_cfg.refine_distortion == "auto" else mapping_cfg.refine_distortion,
        )
    if aligned_in_place(ws):
        log.info("the model in %s was moved into a reference frame by an older occlusar: mapping again", ws.sparse_dir)
        ws.invalidate(["mapping", "alignment"])
    if on_mapping is not None:
        on_mapping()
    mapping = run_mapping(ws, mapping_cfg, features.keypoints, verification.neighbours, force=force)
    force |= note("mapping", mapping)
    alignment = run_alignment(ws, align_config(cfg), force=force)
    note("alignment", alignment)
    result = SfmResult(
        alignment.sparse_dir,
        len(imported.images),
        imported.skipped_files,
        mapping.stats,
        times,
        tuple(skipped),
        matching.matcher,
        len(cameras.groups),
        ws.sfm_report_path,
        alignment,
        keyframes.record if keyframes is not None else None,
    )
    write_json(
        ws.sfm_report_path,
        {
            "photos": result.num_photos,
            "skipped_files": [list(s) for s in imported.skipped_files],
            "matcher": result.matcher,
            "cameras": result.num_cameras,
            "verified_pairs": verification.num_verified_pairs,
            "mapping": mapping.stats,
            "stage_times_s": times,
        },
    )
    return result
