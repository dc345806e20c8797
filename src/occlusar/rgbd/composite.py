"""Depth-based occlusion for RGB-D input: virtual objects drawn where they are nearer than the SENSOR depth.

Poses are the fused trajectory (ws.trajectory_path, from `occlusar fuse`) or --poses-in, matched to the
frames by timestamp. Z_real is the frame's own depth reading; where the sensor has a hole (0) it is filled
from the fused mesh (or --mesh) rendered at that pose, or from the nearest reading 2 px away when that is
nearer (see `real_depth_with_holes_filled`). The per-pixel test and blending are `occlusar.render.composite`'s
(`composite_frame`, `DepthBias`), the virtual layer comes from its `OcclusionRenderer`, drawn with the
sequence's camera in COLMAP's pixel convention. Options the path cannot honour are refused (`REFUSED`).
"""

from __future__ import annotations

import contextlib
import logging
import time
from pathlib import Path

import cv2
import numpy as np

from ..console import progress
from ..errors import InputError, StageFailed
from ..geometry import invert
from ..metrics import nearest_in_time
from ..poses_io import read_tum, write_tum
from ..render.composite import DepthBias, OcclusionRenderer, composite_frame
from ..render.config import CompositeConfig, CompositeResult
from ..render.outputs import claim_outputs, load_objects, stage_config, written_list
from ..video_io import FrameSink, PngFolder
from ..workspace import Workspace, fingerprint_files
from .fuse import STAGE as FUSE_STAGE
from .io import FrameError, RGBDSequence, open_rgbd

log = logging.getLogger(__name__)


def sequence_of_workspace(rgbd_folder: Path, ws: Workspace) -> RGBDSequence:
    """Open the RGB-D folder with the layout, intrinsics, depth scale and max depth `fuse` used."""
    rec = ws.stage(FUSE_STAGE)
    if rec is None or rec.status != "done" or not ws.trajectory_path.exists():
        raise InputError(f"workspace {ws.root} has no fused trajectory: run `occlusar fuse {rgbd_folder} -w {ws.root}` first")
    c = rec.config
    seq = open_rgbd(rgbd_folder, c.get("layout", "auto"), c.get("intrinsics"), c.get("depth_scale"),
                    c.get("max_depth", 4.0))
    if ws.source.get("fingerprint") not in (None, seq.fingerprint()):
        log.warning("%s differs from the sequence workspace %s was fused from", rgbd_folder, ws.root)
    return seq


def poses_for_frames(seq: RGBDSequence, times: np.ndarray, world_from_cam: np.ndarray,
                     max_dt: float = 0.02) -> list[np.ndarray | None]:
    """Per frame: the trajectory's world_from_cam at the nearest timestamp (within max_dt), else None."""
    idx = nearest_in_time([f.timestamp for f in seq.frames], times, max_dt)
    return [world_from_cam[j] if j >= 0 and np.all(np.isfinite(world_from_cam[j])) else None for j in idx]


def real_depth_with_holes_filled(sensor_depth: np.ndarray, mesh_depth: np.ndarray | None,
                                 roi: tuple[int, int, int, int] | None = None, edge_px: int = 2) -> np.ndarray:
    """Z_real inside `roi`: the sensor depth (H, W) where it has a reading, else a fill.

    Depth sensors lose readings mostly in bands along depth discontinuities (structured-light shadows,
    mixed pixels), i.e. exactly on occlusion boundaries. A hole takes the NEARER of the fused mesh's depth
    there (`mesh_depth`, (h, w) inside roi, 0 = none) and the nearest sensor reading within `edge_px`
    pixels: the mesh alone lets a thin foreground edge lost in the band fall back to the background
    (figures in docs/design-notes.md).
    """
    x0, y0, x1, y1 = roi if roi is not None else (0, 0, sensor_depth.shape[1], sensor_depth.shape[0])
    sensor = sensor_depth[y0:y1, x0:x1]
    holes = sensor <= 0
    if not holes.any():
        return sensor
    # nearest reading within edge_px: erosion (a min filter) with holes as +inf, on a margin around roi
    m = edge_px
    ya, yb, xa, xb = max(y0 - m, 0), min(y1 + m, sensor_depth.shape[0]), max(x0 - m, 0), min(x1 + m, sensor_depth.shape[1])
    big = np.where(sensor_depth[ya:yb, xa:xb] > 0, sensor_depth[ya:yb, xa:xb], np.float32(np.inf)).astype(np.float32)
    near = cv2.erode(big, np.ones((2 * m + 1, 2 * m + 1), np.uint8))[y0 - ya:y0 - ya + (y1 - y0), x0 - xa:x0 - xa + (x1 - x0)]
    near[~np.isfinite(near)] = 0
    fill = near
    if mesh_depth is not None:
        both = (mesh_depth > 0) & (near > 0)
        fill = np.where(both, np.minimum(mesh_depth, near), np.maximum(mesh_depth, near))
    return np.where(holes, fill, sensor).astype(np.float32)


STAGE = "rgbd_composite"

REFUSED = {"intrinsics": "--intrinsics: an RGB-D folder is drawn with the camera `fuse` used (give --intrinsics "
                         "to `occlusar fuse`)",
           "estimate_focal": "--estimate-focal: an RGB-D folder is drawn with the camera `fuse` used, and tracked "
                             "by `fuse`, not by the model tracker"}
"""Composite options the RGB-D path cannot honour, with the one-line reason given when they are set."""


def check_options(cfg: CompositeConfig) -> None:
    """InputError naming the first composite option this path cannot honour (see REFUSED)."""
    for key, why in REFUSED.items():
        if getattr(cfg, key):
            raise InputError(f"{why}; drop it for {cfg.video}")
    if cfg.occlusion_pass != "depth-mask":
        log.info("an RGB-D folder is occluded per pixel by its sensor depth; --occlusion-pass is not used")


def run_rgbd_composite(ws: Workspace, cfg: CompositeConfig, force: bool = False, renderer=None) -> CompositeResult:
    """Composite cfg's virtual objects into the RGB-D sequence `cfg.video`, occluded by its sensor depth.

    `ws` holds a finished `fuse` (layout, intrinsics, trajectory, fused mesh). Poses: `cfg.poses_in`
    (TUM, matched by timestamp) or the fused trajectory. Z_real: the sensor depth, its holes filled from
    `cfg.mesh` or the fused mesh (decimated to `cfg.occluder_faces`); `cfg.occlusion` False draws over
    everything. Writes cfg.output (.mp4, or a folder of PNG frames), masks, poses and a without | with
    occlusion comparison, recorded as the workspace's "rgbd_composite" stage.
    """
    check_options(cfg)
    seq = sequence_of_workspace(Path(cfg.video), ws)
    objects = load_objects(cfg)
    mesh_path = _mesh_path(ws, cfg)
    claim_outputs(ws, cfg, mesh_path, STAGE)
    inputs = {"sequence": seq.fingerprint(), "virtual": fingerprint_files(
        [f for p in cfg.virtual for f in Path(p).parent.iterdir() if f.is_file()]),
        "poses": fingerprint_files([Path(cfg.poses_in) if cfg.poses_in else ws.trajectory_path]),
        "mesh": fingerprint_files([mesh_path] if mesh_path else [])}
    written = written_list(ws, STAGE, cfg)
    with ws.run_stage(STAGE, stage_config(cfg), inputs, force=force) as st:
        if st.skipped:
            log.info("composite (RGB-D): unchanged inputs and options, outputs kept (use --force to redo)")
            rec = st.record
            return CompositeResult(cfg.output, cfg.masks_dir, cfg.poses_out, cfg.compare, rec.stats, True)
        st.stats = {**_composite(ws, cfg, seq, objects, mesh_path, renderer), "written": written}
        st.outputs = {k: Path(getattr(cfg, a)).resolve() for k, a in
                      (("output", "output"), ("masks_dir", "masks_dir"), ("poses_out", "poses_out"),
                       ("compare", "compare")) if getattr(cfg, a) is not None}
    return CompositeResult(cfg.output, cfg.masks_dir, cfg.poses_out, cfg.compare, st.stats)


def _composite(ws: Workspace, cfg: CompositeConfig, seq: RGBDSequence, objects, mesh_path, renderer) -> dict:
    from ..render.occluder import load_occluder

    times, wfc = read_tum(Path(cfg.poses_in) if cfg.poses_in else ws.trajectory_path)
    poses = poses_for_frames(seq, times, wfc)
    mesh = None
    if cfg.occlusion and mesh_path is not None:
        mesh = load_occluder(ws, mesh_path, cfg.occluder_faces)[0]
    bias = DepthBias(cfg.depth_bias_abs, cfg.depth_bias_rel)
    # the renderer takes COLMAP's pixel convention; TUM/Open3D intrinsics are OpenCV's (seq.camera converts)
    occ = OcclusionRenderer(seq.K_colmap, seq.width, seq.height, objects, scene_mesh=mesh,
                            renderer=renderer)
    stats = {"rgbd": True, "frames": 0, "frames_with_pose": 0, "lost_frames": 0, "unusable_frames": 0,
             "frames_with_objects_in_view": 0, "frames_with_visible_objects": 0, "hole_pixels_filled": 0,
             "occlusion": cfg.occlusion}
    fps = cfg.fps or _fps(seq)
    t0 = time.perf_counter()
    try:
        with contextlib.ExitStack() as stack:
            out = stack.enter_context(FrameSink(cfg.output, fps, seq.width, seq.height, cfg.encoder_preset))
            cmp = (stack.enter_context(FrameSink(cfg.compare, fps, 2 * seq.width, seq.height, cfg.encoder_preset))
                   if cfg.compare else None)
            masks = stack.enter_context(PngFolder(cfg.masks_dir, fast=True)) if cfg.masks_dir else None
            for frame, world_from_cam in progress(list(zip(seq.frames, poses)), total=len(seq), desc="composite",
                                                  unit="frame"):
                rgb, mask, plain = _one_frame(seq, frame, world_from_cam, occ, bias, stats, cfg.occlusion,
                                              cmp is not None)
                out.write(rgb)
                if cmp is not None:
                    cmp.write(np.concatenate([plain, rgb], axis=1))
                if masks is not None:
                    masks.write(mask)
                stats["frames"] += 1
                stats["frames_with_visible_objects"] += bool(mask.any())
            stats["lost_frames"] = stats["frames"] - stats["frames_with_pose"]
            if stats["frames"] and stats["frames_with_pose"] == 0:
                raise StageFailed(f"0/{stats['frames']} frames of {cfg.video} have a pose in "
                                  f"{cfg.poses_in or ws.trajectory_path} (matched by timestamp): nothing to composite")
    finally:
        occ.close()
    if cfg.poses_out is not None:
        write_tum(cfg.poses_out, np.array([f.timestamp for f in seq.frames]), poses)
    wall = time.perf_counter() - t0
    stats.update(wall_s=round(wall, 2), fps=round(stats["frames"] / max(wall, 1e-9), 2),
                 pose_summary=["frames with a pose", f"{stats['frames_with_pose']}/{stats['frames']}"],
                 occlusion_pass="sensor depth" if cfg.occlusion else "none")
    log.info("composite (RGB-D, sensor depth): %d frames, %d without pose, %d with objects visible, %.1f fps -> %s",
             stats["frames"], stats["lost_frames"], stats["frames_with_visible_objects"], stats["fps"], cfg.output)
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


def _one_frame(seq, frame, world_from_cam, occ: OcclusionRenderer, bias: DepthBias, stats: dict,
               occlusion: bool = True, want_plain: bool = False):
    """(frame with the objects, mask (H, W) uint8, the frame drawn without occlusion or None)."""
    try:
        rgb, depth = seq.read(frame)
    except FrameError as e:
        log.warning("frame %s passed through without objects: %s", frame.name, e)
        stats["unusable_frames"] += 1
        rgb = cv2.imread(str(frame.rgb_path), cv2.IMREAD_COLOR)
        rgb = np.zeros((seq.height, seq.width, 3), np.uint8) if rgb is None else rgb[:, :, ::-1]
        return rgb, np.zeros(rgb.shape[:2], np.uint8), rgb
    empty = np.zeros(rgb.shape[:2], np.uint8)
    if world_from_cam is None:
        return rgb, empty, rgb
    stats["frames_with_pose"] += 1
    layers = occ.render(invert(world_from_cam), occlusion=occlusion)
    if layers is None:
        return rgb, empty, rgb
    stats["frames_with_objects_in_view"] += 1
    plain = None
    if want_plain:
        plain = composite_frame(rgb, layers.rgb, layers.depth, None, bias, layers.alpha, layers.roi)[0]
    if not occlusion:
        out, mask = composite_frame(rgb, layers.rgb, layers.depth, None, bias, layers.alpha, layers.roi)
        return out, mask, plain
    x0, y0, x1, y1 = layers.roi
    stats["hole_pixels_filled"] += int(np.count_nonzero((depth[y0:y1, x0:x1] <= 0) & (layers.depth > 0)))
    real = real_depth_with_holes_filled(depth, layers.real_depth, layers.roi)
    out, mask = composite_frame(rgb, layers.rgb, layers.depth, real, bias, layers.alpha, layers.roi)
    return out, mask, plain


def _fps(seq: RGBDSequence) -> float:
    dt = np.diff([f.timestamp for f in seq.frames])
    dt = dt[dt > 0]
    return float(np.clip(1.0 / np.median(dt), 1.0, 120.0)) if len(dt) else 30.0
