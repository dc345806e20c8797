"""The composite of an RGB-D folder: virtual objects occluded by the sensor depth, recorded as the workspace's
"rgbd_composite" stage.

Poses are the fused trajectory (ws.trajectory_path, from `occlusar fuse`) or --poses-in, matched to the
frames by timestamp; each frame is `rgbd.occlusion.composite_rgbd_frame` (sensor depth as Z_real, its holes
filled from the fused mesh). Options the path cannot honour are refused (`REFUSED`). Outputs are claimed
like the video composite's (`composite.outputs`).
"""

from __future__ import annotations

import contextlib
import logging
import time
from pathlib import Path

import numpy as np

from ..console import progress
from ..errors import InputError, StageFailed
from ..poses_io import read_tum, write_tum
from ..render.composite import DepthBias, OcclusionRenderer
from ..rgbd.fuse import STAGE as FUSE_STAGE
from ..rgbd.io import RGBDSequence, open_rgbd
from ..rgbd.occlusion import composite_rgbd_frame, poses_for_frames
from ..video_io import FrameSink, PngFolder
from ..workspace import Workspace, fingerprint_files
from .config import CompositeConfig, CompositeResult
from .inputs import load_objects, resolve_target
from .occluder import load_occluder
from .outputs import RGBD_STAGE as STAGE
from .outputs import claim_outputs, recorded_outputs, stage_config, written_list

log = logging.getLogger(__name__)


def sequence_of_workspace(rgbd_folder: Path, ws: Workspace) -> RGBDSequence:
    """Open the RGB-D folder with the layout, intrinsics, depth scale and max depth `fuse` used."""
    rec = ws.stage(FUSE_STAGE)
    if rec is None or rec.status != "done" or not ws.trajectory_path.exists():
        raise InputError(
            f"workspace {ws.root} has no fused trajectory: run `occlusar fuse {rgbd_folder} -w {ws.root}` first"
        )
    c = rec.config
    seq = open_rgbd(
        rgbd_folder, c.get("layout", "auto"), c.get("intrinsics"), c.get("depth_scale"), c.get("max_depth", 4.0)
    )
    if ws.source.get("fingerprint") not in (None, seq.fingerprint()):
        log.warning("%s differs from the sequence workspace %s was fused from", rgbd_folder, ws.root)
    return seq


REFUSED = {
    "intrinsics": "--intrinsics: an RGB-D folder is drawn with the camera `fuse` used (give --intrinsics "
    "to `occlusar fuse`)",
    "estimate_focal": "--estimate-focal: an RGB-D folder is drawn with the camera `fuse` used, and tracked "
    "by `fuse`, not by the model tracker",
    "states": "--states: an RGB-D folder is tracked by `fuse`, which reports no tracking states",
}
"""Composite options the RGB-D path cannot honour, with the one-line reason given when they are set."""


def check_options(cfg: CompositeConfig) -> None:
    """InputError naming the first composite option this path cannot honour (see REFUSED)."""
    for key, why in REFUSED.items():
        if getattr(cfg, key):
            raise InputError(f"{why}; drop it for {cfg.video}")
    if cfg.occlusion_pass != "depth-mask":
        log.info("an RGB-D folder is occluded per pixel by its sensor depth; --occlusion-pass is not used")


def run_rgbd_composite(cfg: CompositeConfig, renderer=None) -> CompositeResult:
    """Composite cfg's virtual objects into the RGB-D sequence `cfg.video`, occluded by its sensor depth.

    The workspace (`composite.inputs.resolve_target`) holds a finished `fuse` (layout, intrinsics,
    trajectory, fused mesh). Poses: `cfg.poses_in` (TUM, matched by timestamp) or the fused trajectory.
    Z_real: the sensor depth, its holes filled from `cfg.mesh` or the fused mesh (decimated to
    `cfg.occluder_faces`); `cfg.occlusion` False draws over everything. Writes cfg.output (.mp4, or a folder
    of PNG frames), masks, poses and a without | with occlusion comparison.
    """
    target = resolve_target(cfg)
    ws = target.ws
    check_options(cfg)
    seq = sequence_of_workspace(Path(cfg.video), ws)
    objects = load_objects(cfg, target.placements)
    mesh_path = _mesh_path(ws, cfg)
    claim_outputs(ws, cfg, mesh_path, STAGE)
    inputs = {
        "sequence": seq.fingerprint(),
        "virtual": fingerprint_files([f for p in cfg.virtual for f in Path(p).parent.iterdir() if f.is_file()]),
        "poses": fingerprint_files([Path(cfg.poses_in) if cfg.poses_in else ws.trajectory_path]),
        "mesh": fingerprint_files([mesh_path] if mesh_path else []),
    }
    written = written_list(ws, STAGE, cfg)
    with ws.run_stage(
        STAGE, stage_config(cfg, target.placements, tracker=False), inputs, force=cfg.force, merge_stats=("written",)
    ) as st:
        if st.skipped:
            log.info("composite (RGB-D): unchanged inputs and options, outputs kept (use --force to redo)")
            return _result(cfg, st.record.stats, skipped=True)
        st.stats = {**_composite(ws, cfg, seq, objects, mesh_path, renderer), "written": written}
        st.outputs = recorded_outputs(cfg)
    return _result(cfg, st.stats)


def _result(cfg: CompositeConfig, stats: dict, skipped: bool = False) -> CompositeResult:
    return CompositeResult(cfg.output, cfg.masks_dir, cfg.poses_out, cfg.compare, stats, skipped)


def _composite(ws: Workspace, cfg: CompositeConfig, seq: RGBDSequence, objects, mesh_path, renderer) -> dict:
    times, wfc = read_tum(Path(cfg.poses_in) if cfg.poses_in else ws.trajectory_path)
    poses = poses_for_frames(seq, times, wfc)
    mesh = None
    if cfg.occlusion and mesh_path is not None:
        mesh = load_occluder(ws, mesh_path, cfg.occluder_faces)[0]
    bias = DepthBias(cfg.depth_bias_abs, cfg.depth_bias_rel)
    # the renderer takes COLMAP's pixel convention; TUM/Open3D intrinsics are OpenCV's (seq.camera converts)
    occ = OcclusionRenderer(seq.K_colmap, seq.width, seq.height, objects, scene_mesh=mesh, renderer=renderer)
    stats = {
        "rgbd": True,
        "frames": 0,
        "frames_with_pose": 0,
        "lost_frames": 0,
        "unusable_frames": 0,
        "frames_with_objects_in_view": 0,
        "frames_with_visible_objects": 0,
        "hole_pixels_filled": 0,
        "occlusion": cfg.occlusion,
    }
    fps = cfg.fps or _fps(seq)
    t0 = time.perf_counter()
    try:
        with contextlib.ExitStack() as stack:
            out = stack.enter_context(FrameSink(cfg.output, fps, seq.width, seq.height, cfg.encoder_preset))
            cmp = (
                stack.enter_context(FrameSink(cfg.compare, fps, 2 * seq.width, seq.height, cfg.encoder_preset))
                if cfg.compare
                else None
            )
            masks = stack.enter_context(PngFolder(cfg.masks_dir, fast=True)) if cfg.masks_dir else None
            for frame, world_from_cam in progress(
                list(zip(seq.frames, poses)), total=len(seq), desc="composite", unit="frame"
            ):
                rgb, mask, plain = composite_rgbd_frame(
                    seq, frame, world_from_cam, occ, bias, stats, cfg.occlusion, cmp is not None
                )
                out.write(rgb)
                if cmp is not None:
                    cmp.write(np.concatenate([plain, rgb], axis=1))
                if masks is not None:
                    masks.write(mask)
                stats["frames"] += 1
                stats["frames_with_visible_objects"] += bool(mask.any())
            stats["lost_frames"] = stats["frames"] - stats["frames_with_pose"]
            if stats["frames"] and stats["frames_with_pose"] == 0:
                raise StageFailed(
                    f"0/{stats['frames']} frames of {cfg.video} have a pose in "
                    f"{cfg.poses_in or ws.trajectory_path} (matched by timestamp): nothing to composite"
                )
    finally:
        occ.close()
    if cfg.poses_out is not None:
        write_tum(cfg.poses_out, np.array([f.timestamp for f in seq.frames]), poses, camera=seq.camera)
    wall = time.perf_counter() - t0
    stats.update(
        wall_s=round(wall, 2),
        fps=round(stats["frames"] / max(wall, 1e-9), 2),
        pose_summary=["frames with a pose", f"{stats['frames_with_pose']}/{stats['frames']}"],
        occlusion_pass="sensor depth" if cfg.occlusion else "none",
        camera=seq.camera.to_json(),
    )
    log.info(
        "composite (RGB-D, sensor depth): %d frames, %d without pose, %d with objects visible, %.1f fps -> %s",
        stats["frames"],
        stats["lost_frames"],
        stats["frames_with_visible_objects"],
        stats["fps"],
        cfg.output,
    )
    return stats


def _mesh_path(ws: Workspace, cfg: CompositeConfig) -> Path | None:
    """The mesh filling sensor holes: --mesh, else the fused mesh (None, with a warning, when there is none)."""
    if not cfg.occlusion:
        return None
    if cfg.mesh is not None:
        if not Path(cfg.mesh).is_file():
            raise InputError(f"scene mesh {cfg.mesh} does not exist")
        return Path(cfg.mesh)
    if not ws.scene_ply.exists():
        log.warning("no fused mesh at %s: sensor holes stay holes (virtual objects show there)", ws.scene_ply)
        return None
    return ws.scene_ply


def _fps(seq: RGBDSequence) -> float:
    dt = np.diff([f.timestamp for f in seq.frames])
    dt = dt[dt > 0]
    return float(np.clip(1.0 / np.median(dt), 1.0, 120.0)) if len(dt) else 30.0
