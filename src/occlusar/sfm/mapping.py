"""Mapping stage: incremental SfM with bundle adjustment; the largest model goes to `ws.sparse_dir`.

Further disconnected models go to `ws.sparse_others_dir/1, 2, ...` and are reported (which photos).
Both folders are built under temporary names and renamed into place only when mapping succeeded, so a
killed or failed run leaves any earlier model untouched.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from ..atomic import atomic_path, scratch_dir
from ..console import progress
from ..errors import StageFailed
from ..workspace import Workspace
from . import colmap_adapter as colmap
from . import distortion_select, intrinsics_refine

log = logging.getLogger(__name__)

STAGE = "mapping"
UPSTREAM = ("verification",)


@dataclass(frozen=True)
class MappingConfig:
    """Options of the incremental mapper.

    The initial-pair and registration thresholds are lower than COLMAP's (100 inliers, 16 degrees, 30
    inliers): COLMAP's defaults leave views of weakly textured or sparse rings unregistered (figures in
    docs/design-notes.md).
    """

    init_min_num_inliers: int = 50
    init_min_tri_angle: float = 8.0
    abs_pose_min_num_inliers: int = 15
    refine_focal_length: bool = True
    refine_extra_params: bool = True
    refine_principal_point: str = "auto"
    """auto | on | off: a final global adjustment with the principal point free, kept when the photos
    constrain it (auto: the test in sfm/intrinsics_refine.py), always (on) or never run (off)."""
    refine_distortion: str = "auto"
    """auto | on | off: the mapper's distortion terms held at 0 when the distortion they describe is within
    the noise and an adjustment without them reprojects as well (auto: sfm/distortion_select.py), kept
    always (on) or never (off)."""
    final_loss_noise: float = 1.0
    """Soft-L1 scale of one last global adjustment after both decisions, in units of the observation noise of
    one coordinate (sfm/intrinsics_refine.final_adjustment); 0: none. Never run when the focal is held."""
    seed: int = 0
    num_threads: int = 1
    """Threads of COLMAP's incremental pipeline. On threads the same database gave one of two models from run
    to run (the 100-photo scaling room: 9,886 or 9,891 points, the second in 3 of 9 runs). On one thread it
    gives the same model every run, in the same time: its bundle adjustments run on one thread anyway below
    `colmap_adapter.BA_THREADS_FROM_RESIDUALS`."""


@dataclass(frozen=True)
class MappingResult:
    sparse_dir: Path
    stats: dict
    """num_registered, registered (names), num_points, mean_reprojection_error_px, mean_track_length,
    others ([{"index", "num_registered", "registered"}]), unregistered ({name: reason}), principal_point
    (the refinement's decision and figures: `intrinsics_refine.PrincipalPointResult.stats`), distortion
    (the distortion decision: `distortion_select.DistortionResult.stats`), final_adjustment
    (`intrinsics_refine.FinalAdjustmentResult.stats`)."""
    skipped: bool = False


def unregistered_reasons(
    names: list[str], registered: set[str], keypoints: dict, neighbours: dict, others: list[dict]
) -> dict[str, str]:
    """Why each photo outside the main model is missing from it (pure function)."""
    in_other = {n: o for o in others for n in o["registered"]}
    out = {}
    for n in names:
        if n in registered:
            continue
        if keypoints.get(n, 0) == 0:
            out[n] = "no SIFT features"
        elif neighbours.get(n, 0) == 0:
            out[n] = "no verified matches with any other photo"
        elif n in in_other:
            o = in_other[n]
            out[n] = f"in separate model {o['index']} ({o['num_registered']} photos)"
        else:
            out[n] = "not registered (too few 2D-3D matches)"
    return out


def run_mapping(
    ws: Workspace, cfg: MappingConfig, keypoints: dict, neighbours: dict, force: bool = False
) -> MappingResult:
    """Run incremental mapping on `ws.database_path`; raises StageFailed when nothing reconstructs."""
    with ws.run_stage(STAGE, cfg, upstream=UPSTREAM, force=force) as st:
        if st.skipped:
            return MappingResult(ws.sparse_dir, st.record.stats, skipped=True)
        names = sorted(keypoints)
        with (
            scratch_dir(ws.root, "mapping") as scratch,
            atomic_path(ws.sparse_dir) as tmp_main,
            atomic_path(ws.sparse_others_dir) as tmp_others,
        ):
            with colmap.colmap_log(ws.log_file(STAGE)):  # the bar must be made inside: it keeps the terminal
                bar = progress(total=len(names), desc="mapping", unit="img")
                recs = colmap.incremental_mapping(
                    ws.database_path, ws.images_dir, scratch, cfg, on_image=lambda: bar.update(1)
                )
                bar.close()
                if not recs:
                    raise StageFailed(_nothing_message(names, neighbours))
                pp = intrinsics_refine.refine_principal_point(recs[0], cfg.refine_principal_point)
                dist = distortion_select.select_distortion(
                    pp.reconstruction,
                    cfg.refine_distortion,
                    refine_principal_point=bool(pp.stats["refined"]),
                    # held, the point leaves the mapper's model as it was: the adjustment it was tested
                    # against is the distortion test's own with the terms free
                    free_fit=pp.fixed if pp.reconstruction is recs[0] else None,
                )
                final = intrinsics_refine.final_adjustment(
                    dist.reconstruction,
                    cfg.final_loss_noise if cfg.refine_focal_length else 0.0,
                    refine_principal_point=bool(pp.stats["refined"]),
                    zero_extra_params=not dist.stats["kept"],
                )
            log.debug("principal point: %s", intrinsics_refine.summary_text(pp.stats))
            log.info("distortion: %s", distortion_select.summary_text(dist.stats))
            stats = colmap.reconstruction_stats(final.reconstruction)
            stats["principal_point"] = pp.stats
            stats["distortion"] = dist.stats
            stats["final_adjustment"] = final.stats
            colmap.write_reconstruction(final.reconstruction, tmp_main)
            tmp_others.mkdir()
            others = []
            for i, rec in enumerate(recs[1:], start=1):
                colmap.write_reconstruction(rec, tmp_others / str(i))
                o = colmap.reconstruction_stats(rec)
                others.append({"index": i, "num_registered": o["num_registered"], "registered": o["registered"]})
        stats["others"] = others
        stats["unregistered"] = unregistered_reasons(names, set(stats["registered"]), keypoints, neighbours, others)
        for o in others:
            log.warning(
                "separate model %d with %d photos (%s) kept in %s",
                o["index"],
                o["num_registered"],
                ", ".join(o["registered"]),
                ws.sparse_others_dir / str(o["index"]),
            )
        st.outputs = {"sparse": ws.sparse_dir, "others": ws.sparse_others_dir}
        st.stats = stats
    return MappingResult(ws.sparse_dir, st.record.stats)


def _nothing_message(names: list[str], neighbours: dict) -> str:
    linked = sorted(n for n in names if neighbours.get(n, 0) > 0)
    if not linked:
        return (
            f"nothing could be reconstructed: none of the {len(names)} photos share verified matches "
            "(do they overlap?); registered: none"
        )
    return (
        f"nothing could be reconstructed: no pair of photos gave a usable initial geometry "
        f"({len(linked)} of {len(names)} photos have verified matches: {', '.join(linked)}); registered: none"
    )
