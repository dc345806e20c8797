"""Depth-based occlusion for RGB-D input: virtual objects drawn where they are nearer than the SENSOR depth.

Poses are the fused trajectory (ws.trajectory_path, from `occlusar fuse`), matched to the frames by
timestamp. Z_real is the frame's own depth reading; where the sensor has a hole (0) it is filled from the
fused mesh rendered at that pose, or from the nearest reading 2 px away when that is nearer (see
`real_depth_with_holes_filled`). The per-pixel test and blending are `occlusar.render.composite`'s
(`composite_frame`, `DepthBias`), the virtual layer comes from its `OcclusionRenderer`.
"""

from __future__ import annotations

import contextlib
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..atomic import atomic_path
from ..console import progress
from ..errors import InputError
from ..geometry import invert
from ..poses_io import read_tum, write_tum
from ..render.composite import DepthBias, OcclusionRenderer, composite_frame
from ..render.virtual import VirtualObject, load_virtual
from ..video_io import VideoWriter
from ..workspace import Workspace
from .fuse import STAGE as FUSE_STAGE
from .io import FrameError, RGBDSequence, open_rgbd

log = logging.getLogger(__name__)
VIDEO_SUFFIXES = {".mp4", ".mov", ".mkv", ".avi"}


@dataclass(frozen=True)
class RGBDCompositeResult:
    """Where the outputs went and per-run figures."""

    output: Path
    masks_dir: Path | None
    poses_out: Path | None
    stats: dict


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
    out = []
    for f in seq.frames:
        j = int(np.argmin(np.abs(times - f.timestamp))) if len(times) else -1
        ok = j >= 0 and abs(times[j] - f.timestamp) <= max_dt and np.all(np.isfinite(world_from_cam[j]))
        out.append(world_from_cam[j] if ok else None)
    return out


def real_depth_with_holes_filled(sensor_depth: np.ndarray, mesh_depth: np.ndarray | None,
                                 roi: tuple[int, int, int, int] | None = None, edge_px: int = 2) -> np.ndarray:
    """Z_real inside `roi`: the sensor depth (H, W) where it has a reading, else a fill.

    Depth sensors lose readings mostly in bands along depth discontinuities (structured-light shadows,
    mixed pixels), i.e. exactly on occlusion boundaries. A hole takes the NEARER of the fused mesh's depth
    there (`mesh_depth`, (h, w) inside roi, 0 = none) and the nearest sensor reading within `edge_px`
    pixels: the mesh alone lets a thin foreground edge lost in the band fall back to the background
    (synthetic Kinect noise, true poses: pooled IoU 0.974 with the mesh alone, 0.983 with this rule,
    1.000 with the true depth in the holes).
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


def run_rgbd_composite(video: Path, virtual: list, workspace, output: Path, masks_dir: Path | None = None,
                       poses_out: Path | None = None, compare: Path | None = None, force: bool = False,
                       depth_bias: DepthBias = DepthBias(), fill_holes: bool = True, renderer=None
                       ) -> RGBDCompositeResult:
    """Composite `virtual` (OBJ paths or VirtualObjects) into the RGB-D sequence `video`, occluded by its depth.

    `workspace` is a Workspace (or its folder) holding a finished `fuse`. Writes `output` (.mp4, or a folder
    of PNG frames), `masks_dir/000000.png ...` (255 where a virtual pixel is visible) and `poses_out` (TUM).
    """
    ws = workspace if isinstance(workspace, Workspace) else Workspace(workspace)
    if compare is not None:
        log.warning("--compare is not supported for RGB-D input; ignored")
    seq = sequence_of_workspace(Path(video), ws)
    times, wfc = read_tum(ws.trajectory_path)
    poses = poses_for_frames(seq, times, wfc)
    objects = [v if isinstance(v, VirtualObject) else load_virtual(v) for v in virtual]
    mesh = _load_mesh(ws) if fill_holes else None
    occ = OcclusionRenderer(seq.K_opencv, seq.width, seq.height, objects, scene_mesh=mesh, renderer=renderer)
    stats = {"frames": 0, "frames_without_pose": 0, "unusable_frames": 0, "frames_with_objects_in_view": 0,
             "hole_pixels_filled": 0}
    t0 = time.perf_counter()
    try:
        with contextlib.ExitStack() as stack:
            write = _frame_sink(stack, Path(output), _fps(seq), seq.width, seq.height)
            mdir = None
            if masks_dir is not None:
                mdir = stack.enter_context(atomic_path(Path(masks_dir)))
                mdir.mkdir(parents=True)
            for i, (frame, world_from_cam) in enumerate(progress(list(zip(seq.frames, poses)), total=len(seq),
                                                                 desc="composite", unit="frame")):
                out, mask = _one_frame(seq, frame, world_from_cam, occ, depth_bias, stats)
                write(out)
                if mdir is not None:
                    cv2.imwrite(str(mdir / f"{i:06d}.png"), mask, [cv2.IMWRITE_PNG_COMPRESSION, 1])
                stats["frames"] += 1
    finally:
        occ.close()
    if poses_out is not None:
        write_tum(poses_out, np.array([f.timestamp for f in seq.frames]), poses)
    wall = time.perf_counter() - t0
    stats.update(wall_s=round(wall, 2), fps=round(stats["frames"] / max(wall, 1e-9), 2))
    log.info("composite (RGB-D, sensor depth): %d frames, %d without pose, %d with objects in view, %.1f fps -> %s",
             stats["frames"], stats["frames_without_pose"], stats["frames_with_objects_in_view"], stats["fps"], output)
    return RGBDCompositeResult(Path(output), Path(masks_dir) if masks_dir else None,
                               Path(poses_out) if poses_out else None, stats)


def _one_frame(seq, frame, world_from_cam, occ: OcclusionRenderer, bias: DepthBias, stats: dict):
    try:
        rgb, depth = seq.read(frame)
    except FrameError as e:
        log.warning("frame %s passed through without objects: %s", frame.name, e)
        stats["unusable_frames"] += 1
        rgb = cv2.imread(str(frame.rgb_path), cv2.IMREAD_COLOR)
        rgb = np.zeros((seq.height, seq.width, 3), np.uint8) if rgb is None else rgb[:, :, ::-1]
        return rgb, np.zeros(rgb.shape[:2], np.uint8)
    empty = np.zeros(rgb.shape[:2], np.uint8)
    if world_from_cam is None:
        stats["frames_without_pose"] += 1
        return rgb, empty
    layers = occ.render(invert(world_from_cam))
    if layers is None:
        return rgb, empty
    stats["frames_with_objects_in_view"] += 1
    x0, y0, x1, y1 = layers.roi
    stats["hole_pixels_filled"] += int(np.count_nonzero((depth[y0:y1, x0:x1] <= 0) & (layers.depth > 0)))
    real = real_depth_with_holes_filled(depth, layers.real_depth, layers.roi)
    return composite_frame(rgb, layers.rgb, layers.depth, real, bias, layers.alpha, layers.roi)


def _fps(seq: RGBDSequence) -> float:
    dt = np.diff([f.timestamp for f in seq.frames])
    dt = dt[dt > 0]
    return float(np.clip(1.0 / np.median(dt), 1.0, 120.0)) if len(dt) else 30.0


def _load_mesh(ws: Workspace):
    import trimesh

    if not ws.scene_ply.exists():
        log.warning("no fused mesh at %s: sensor holes stay holes (virtual objects show there)", ws.scene_ply)
        return None
    m = trimesh.load(str(ws.scene_ply), force="mesh", process=False)
    return m if len(m.faces) else None


def _frame_sink(stack: contextlib.ExitStack, path: Path, fps: float, width: int, height: int):
    if path.suffix.lower() in VIDEO_SUFFIXES:
        writer = stack.enter_context(VideoWriter(path, fps, width, height))
        return writer.write
    folder = stack.enter_context(atomic_path(path))
    folder.mkdir(parents=True)
    n = [0]

    def write(rgb):
        cv2.imwrite(str(folder / f"{n[0]:06d}.png"), rgb[..., ::-1])
        n[0] += 1

    return write
