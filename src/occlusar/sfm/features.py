"""Feature extraction stage: SIFT keypoints and descriptors of every working copy (pycolmap, CPU).

The database is built under a temporary name and renamed onto `ws.database_path` when complete.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from ..atomic import atomic_path
from ..console import progress
from ..workspace import Workspace
from . import colmap_adapter as colmap
from .cameras import CameraInitResult

log = logging.getLogger(__name__)

STAGE = "features"


@dataclass(frozen=True)
class FeatureConfig:
    """Options of the feature extraction stage."""

    max_num_features: int = 8192
    """Most SIFT features kept per image."""
    num_threads: int = -1


@dataclass(frozen=True)
class FeatureResult:
    database_path: Path
    keypoints: dict  # {image name: number of SIFT keypoints}
    skipped: bool = False


def run_features(ws: Workspace, cfg: FeatureConfig, cameras: CameraInitResult, force: bool = False
                 ) -> FeatureResult:
    """Extract SIFT features of all photos into a fresh `ws.database_path`, one camera per camera group."""
    inputs = {"cameras": ws.stage("camera_init").fingerprint}
    with ws.run_stage(STAGE, cfg, inputs, force=force) as st:
        if st.skipped:
            return FeatureResult(ws.database_path, st.record.stats["keypoints"], skipped=True)
        with atomic_path(ws.database_path) as tmp, colmap.colmap_log(ws.log_file(STAGE)):
            bar = progress(total=sum(len(g.images) for g in cameras.groups), desc="features", unit="img")
            for g in cameras.groups:
                colmap.extract_sift(tmp, ws.images_dir, list(g.images), g.model,
                                    list(g.params) if g.prior_focal else None, cfg.max_num_features,
                                    cfg.num_threads)
                bar.update(len(g.images))
            bar.close()
            colmap.number_images_by_name(tmp)
            keypoints = {n: d["keypoints"] for n, d in colmap.database_images(tmp).items()}
        empty = sorted(n for n, k in keypoints.items() if k == 0)
        if empty:
            log.warning("no SIFT features in %d photos: %s", len(empty), ", ".join(empty))
        st.outputs = {"database": ws.database_path}
        st.stats = {"keypoints": keypoints,
                    "mean_keypoints": round(sum(keypoints.values()) / max(1, len(keypoints)))}
    return FeatureResult(ws.database_path, keypoints)
