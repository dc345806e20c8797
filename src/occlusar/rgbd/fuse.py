"""The `fuse` stage: RGB-D frames -> frame-to-model ICP tracking + TSDF fusion -> trajectory and scene mesh.

Per frame (KinectFusion): the depth is bilateral-filtered for tracking, turned into a vertex/normal pyramid,
and aligned by point-to-plane ICP to the model depth raycast from the fused volume at the last tracked
pose (frame-to-model), starting from the previous pose. A tracked frame's raw depth is fused into the TSDF.
A frame whose alignment fails (too few matches, large residual) is reported and left out of the volume.
The world frame is the first frame's camera. Outputs: ws.trajectory_path (TUM, world_from_cam),
ws.scene_ply and ws.scene_obj.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..atomic import atomic_path
from ..camera import Camera
from ..console import progress
from ..errors import StageFailed
from ..geometry import invert
from ..poses_io import write_tum
from ..workspace import Workspace
from .icp import ICPConfig, icp, normal_map, pyramid, vertex_map
from .io import FrameError, RGBDSequence, open_rgbd
from .mesh_io import write_obj
from .tsdf import TSDFVolume
from .watchdog import CallBudget

log = logging.getLogger(__name__)
STAGE = "fuse"


@dataclass(frozen=True)
class FuseConfig:
    """Options of `occlusar fuse`."""

    rgbd: Path
    """RGB-D folder (TUM: rgb.txt, depth.txt, rgb/, depth/; Redwood: color/, depth/)."""
    layout: str = "auto"
    """tum, redwood or auto."""
    intrinsics: Camera | None = None
    """The sensor's camera (`camera.parse_intrinsics`, OpenCV pixel convention); default: the folder's
    intrinsics.json, else per layout (`rgbd.io.DEFAULT_INTRINSICS`)."""
    depth_scale: float | None = None
    """Depth units per metre; default 5000 (TUM) or 1000 (Redwood)."""
    max_depth: float = 4.0
    """Depth readings beyond this (metres) are ignored."""
    voxel_size: float = 0.01
    """TSDF voxel size (metres)."""
    trunc_voxels: float = 4.0
    """TSDF truncation distance in voxels."""
    mesh_weight_threshold: float = 3.0
    """Mesh only voxels observed by at least this many frames (0 keeps single-view surfaces)."""
    model_scale: float = 0.5
    """Resolution of the raycast model map that frames are tracked against, relative to the frames (the map
    is kept at least 160 px wide): a smaller map raycasts faster and tracks slightly worse
    (docs/design-notes.md)."""
    model_every: int = 1
    """Raycast the model map every N tracked frames (frames between are tracked against the last map,
    at its pose); 1 = every frame, as KinectFusion. 2 loses many frames over whole sequences, cause not
    found (docs/design-notes.md)."""
    constant_velocity: bool = False
    """Always also try ICP from the previous pose times the last frame-to-frame motion (else only when the
    previous-pose start fails or ends with a residual above half of `icp.max_rms`), keep the better."""
    icp: ICPConfig = field(default_factory=ICPConfig)
    """Point-to-plane ICP settings."""
    bilateral: bool = True
    """Bilateral-filter the depth used for tracking (the raw depth is fused)."""
    max_frames: int = 0
    """Use only the first N frames (0 = all)."""
    stride: int = 1
    """Use every N-th frame."""
    timeout_s: float = 120.0
    """Seconds one frame (tracking and fusion) or the final mesh extraction may take; past it the stage stops
    with an error naming the frame, rather than waiting forever on a library call that hangs (0 = no limit)."""


@dataclass(frozen=True)
class FuseResult:
    """Paths and figures of a finished fuse stage."""

    trajectory: Path
    scene_ply: Path
    scene_obj: Path
    stats: dict
    skipped: bool = False


def open_sequence(cfg: FuseConfig) -> RGBDSequence:
    """The RGB-D sequence named by the config."""
    return open_rgbd(cfg.rgbd, cfg.layout, cfg.intrinsics, cfg.depth_scale, cfg.max_depth)


def run_fuse(ws: Workspace, cfg: FuseConfig, force: bool = False) -> FuseResult:
    """Track and fuse the sequence into `ws`; skipped when done with the same config and input."""
    seq = open_sequence(cfg)
    fp = seq.fingerprint()
    ws.bind_source("rgbd", cfg.rgbd, fp, force)
    inputs = {"rgbd": fp}
    with ws.run_stage(STAGE, cfg, inputs, force=force) as st:
        if st.skipped:
            log.info("fuse: up to date, skipped (use --force to redo)")
            return FuseResult(ws.trajectory_path, ws.scene_ply, ws.scene_obj, st.record.stats, skipped=True)
        times, world_from_cam, vol, stats = track_and_fuse(seq, cfg)
        with CallBudget(cfg.timeout_s, STAGE) as budget:
            mesh = budget.run("mesh extraction", vol.extract_mesh, cfg.mesh_weight_threshold)
        if len(mesh.faces) == 0:
            raise StageFailed("fuse: the fused volume holds no surface (check --depth-scale and --max-depth)")
        write_tum(ws.trajectory_path, times, world_from_cam)
        with atomic_path(ws.scene_ply) as tmp:
            mesh.export(tmp)
        with atomic_path(ws.scene_obj) as tmp:
            # trimesh's OBJ export took 2.6 CPU s for the fr1_rpy mesh, a compiled writer 0.13 s
            write_obj(tmp, mesh.vertices, mesh.faces, mesh.visual.vertex_colors[:, :3] / 255.0)
        stats.update(mesh_vertices=len(mesh.vertices), mesh_faces=len(mesh.faces))
        st.outputs = {"trajectory": ws.trajectory_path, "scene_ply": ws.scene_ply, "scene_obj": ws.scene_obj}
        st.stats = stats
    return FuseResult(ws.trajectory_path, ws.scene_ply, ws.scene_obj, stats)


def tracking_depth(depth: np.ndarray, bilateral: bool) -> np.ndarray:
    """Depth for ICP: bilateral-filtered (5 px, 3 cm) where there is a reading, as KinectFusion."""
    if not bilateral:
        return depth
    f = cv2.bilateralFilter(depth, 5, 0.03, 4.5)
    return np.where(depth > 0, f, 0).astype(np.float32)


class Tracker:
    """Frame-to-model tracking state: the volume, the last tracked pose and the model map raycast there."""

    def __init__(self, seq: RGBDSequence, cfg: FuseConfig):
        self.cfg, self.K_opencv = cfg, seq.K_opencv
        self.vol = TSDFVolume(cfg.voxel_size, cfg.trunc_voxels, cfg.max_depth)
        # the model map: model_scale of the frame, but not under 160 px wide (a smaller map loses tracking)
        scale = min(1.0, max(cfg.model_scale, 160 / seq.width))
        self.wm, self.hm = round(seq.width * scale), round(seq.height * scale)
        sx, sy = self.wm / seq.width, self.hm / seq.height
        self.Km = seq.camera.scaled_by(sx, sy).K_opencv
        self.world_from_last: np.ndarray | None = None
        self._last_depth: np.ndarray | None = None  # the depth last fused, at world_from_last
        self._model = None  # (world_from_ref, vertices, normals) of the last raycast
        self._since_raycast = 0
        self._velocity = np.eye(4)  # prev_from_cam of the last tracked step
        self.timing = {"icp_s": 0.0, "raycast_s": 0.0, "integrate_s": 0.0, "pyramid_s": 0.0}

    def prepare(self, depth: np.ndarray) -> list:
        """The frame's ICP source pyramid (from the tracking depth); thread-safe, so the next frame's pyramid
        is built in the decode thread while this frame is tracked and fused (the numba kernels drop the GIL)."""
        t = time.perf_counter()
        src = pyramid(
            tracking_depth(depth, self.cfg.bilateral),
            self.K_opencv,
            len(self.cfg.icp.iterations),
            self.cfg.icp.fine_step,
        )
        self.timing["pyramid_s"] += time.perf_counter() - t  # only the decode thread writes this entry
        return src

    def step(self, rgb: np.ndarray, depth: np.ndarray, src: list | None = None) -> tuple[np.ndarray | None, str]:
        """Track one frame and fuse it; returns (world_from_cam or None, failure reason).

        `src` is the frame's `prepare(depth)` when already built."""
        if self.world_from_last is None:
            self._integrate(depth, rgb, np.eye(4))
            return np.eye(4), ""
        t = time.perf_counter()
        if self._model is None or self._since_raycast >= self.cfg.model_every:
            ref = self.world_from_last
            # the rays start a little in front of what the last fused frame, seen from this very pose, read
            start = ray_starts(self._last_depth, self.wm, self.hm, 1.5 * self.cfg.trunc_voxels * self.cfg.voxel_size)
            model = self.vol.raycast_depth(self.Km, invert(ref), self.wm, self.hm, start=start)
            Vt = vertex_map(model, self.Km)
            self._model = (ref, Vt, normal_map(Vt))
            self._since_raycast = 0
        ref, Vt, Nt = self._model
        self._since_raycast += 1
        t1 = time.perf_counter()
        if src is None:
            src = self.prepare(depth)
        # initial guess: the previous frame's pose (KinectFusion); when that does not converge cleanly, retry
        # from the constant-velocity prediction and keep the better of the two
        prev = np.eye(4) if ref is self.world_from_last else invert(ref) @ self.world_from_last
        res = icp(src, Vt, Nt, self.Km, prev, self.cfg.icp)
        if self.cfg.constant_velocity or not res.ok or res.rms > 0.5 * self.cfg.icp.max_rms:
            alt = icp(src, Vt, Nt, self.Km, prev @ self._velocity, self.cfg.icp)
            if (alt.ok, alt.inlier_fraction - alt.rms / self.cfg.icp.max_rms) > (
                res.ok,
                res.inlier_fraction - res.rms / self.cfg.icp.max_rms,
            ):
                res = alt
        t2 = time.perf_counter()
        self.timing["raycast_s"] += t1 - t
        self.timing["icp_s"] += t2 - t1
        if not res.ok:
            self._velocity = np.eye(4)
            return None, res.reason
        world_from_cam = ref @ res.ref_from_cam
        self._velocity = invert(self.world_from_last) @ world_from_cam
        self._integrate(depth, rgb, world_from_cam)
        return world_from_cam, ""

    def _integrate(self, depth, rgb, world_from_cam) -> None:
        t = time.perf_counter()
        self.vol.integrate(depth, rgb, self.K_opencv, invert(world_from_cam))
        self.timing["integrate_s"] += time.perf_counter() - t
        self.world_from_last = world_from_cam
        self._last_depth = depth


def ray_starts(depth: np.ndarray, width: int, height: int, margin: float) -> np.ndarray:
    """(height, width) float32 start depths for the model raycast from the pose where `depth` (H, W) float32
    metres was fused: the nearest reading within 2 pixels (at the depth's size) less `margin` metres, 0 (the
    ray's whole range) where there is none. The raycast restarts a ray that begins behind a surface."""
    d = np.where(depth > 0, depth, np.float32(np.inf)).astype(np.float32)
    d = cv2.erode(d, np.ones((5, 5), np.uint8))  # min filter
    d = cv2.resize(d, (width, height), interpolation=cv2.INTER_NEAREST)
    return np.where(np.isfinite(d), np.maximum(d - margin, 0), 0).astype(np.float32)


def track_and_fuse(seq: RGBDSequence, cfg: FuseConfig):
    """Run the tracker over the sequence: (times (N,), [world_from_cam or None], TSDFVolume, stats)."""
    frames = seq.frames[:: max(1, cfg.stride)]
    if cfg.max_frames:
        frames = frames[: cfg.max_frames]
    tracker = Tracker(seq, cfg)
    budget = CallBudget(cfg.timeout_s, STAGE)  # a frame that hangs stops the stage with its name
    times, poses, bad, lost = [], [], [], []
    t_start = time.perf_counter()
    t_read = 0.0
    # decode the next pair and build its ICP pyramid while this one is tracked and fused
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending = pool.submit(_read, seq, frames[0], tracker) if frames else None
        for k, frame in enumerate(progress(frames, total=len(frames), desc="fuse", unit="frame")):
            times.append(frame.timestamp)
            t = time.perf_counter()
            rgb, depth, src, error = pending.result()
            t_read += time.perf_counter() - t
            pending = pool.submit(_read, seq, frames[k + 1], tracker) if k + 1 < len(frames) else None
            if error:
                bad.append(error)
                poses.append(None)
                continue
            world_from_cam, reason = budget.run(
                f"frame {k + 1}/{len(frames)} ({frame.name})", tracker.step, rgb, depth, src
            )
            if world_from_cam is None:
                lost.append(f"{frame.name} ({reason})")
            poses.append(world_from_cam)
    budget.close()
    wall = time.perf_counter() - t_start
    if bad:
        log.warning("skipped %d unusable frames: %s%s", len(bad), "; ".join(bad[:3]), " ..." if len(bad) > 3 else "")
    if lost:
        log.warning(
            "tracking failed on %d frames (kept out of the model): %s%s",
            len(lost),
            "; ".join(lost[:3]),
            " ..." if len(lost) > 3 else "",
        )
    tracked = sum(p is not None for p in poses)
    if tracked < 2:
        raise StageFailed(f"fuse: only {tracked} of {len(frames)} frames could be tracked")
    n = max(tracked - 1, 1)
    tm = tracker.timing
    stats = {
        "frames": len(frames),
        "tracked": tracked,
        "lost": len(lost),
        "skipped": len(bad),
        "fps": round(len(frames) / wall, 2),
        "wall_s": round(wall, 2),
        "read_wait_ms": round(1e3 * t_read / len(frames), 1),
        "raycast_ms": round(1e3 * tm["raycast_s"] / n, 1),
        "icp_ms": round(1e3 * tm["icp_s"] / n, 1),
        "integrate_ms": round(1e3 * tm["integrate_s"] / tracked, 1),
        "pyramid_ms": round(1e3 * tm["pyramid_s"] / len(frames), 1),  # in the decode thread, overlapped
        "width": seq.width,
        "height": seq.height,
        "lost_frames": lost[:20],
        "skipped_frames": bad[:20],
    }
    return np.array(times), poses, tracker.vol, stats


def _read(seq: RGBDSequence, frame, tracker: Tracker) -> tuple:
    """(rgb, depth, ICP source pyramid, "") of a frame, or (None, None, None, error)."""
    try:
        rgb, depth = seq.read(frame)
    except FrameError as e:
        return None, None, None, str(e)
    return rgb, depth, tracker.prepare(depth), ""
