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
import math
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from ..atomic import atomic_path
from ..console import progress
from ..errors import StageFailed
from ..geometry import invert
from ..poses_io import write_tum
from ..workspace import Workspace
from .config import FuseConfig, open_sequence, selected_frames
from .early import EarlyDecode
from .icp import icp, normal_map, pyramid, vertex_map
from .io import FrameError, RGBDSequence
from .mesh_io import write_obj, write_ply
from .tsdf import TSDFVolume, warm_mesh_kernels
from .watchdog import CallBudget

log = logging.getLogger(__name__)
STAGE = "fuse"
READ_AHEAD = 3
"""Frames decoded (and their ICP pyramids built) ahead of the one being tracked."""
RAY_MARGIN_TRUNC = 0.75
"""A model ray starts this many truncation distances in front of what the last tracked frame read there."""
RAY_FILL_PX = 12
"""Rays through holes of the last tracked frame start in front of its nearest reading within this many pixels."""
RAY_SPAN_TRUNC = 3.0
"""A model ray from such a start ends this many truncation distances beyond it: a tenth of the rays found no
surface there and marched on, a fifth of all samples, for 0.6 % of the map's depths (fr1_rpy frame 80)."""


@dataclass(frozen=True)
class FuseResult:
    """Paths and figures of a finished fuse stage."""

    trajectory: Path
    scene_ply: Path
    scene_obj: Path
    stats: dict
    skipped: bool = False


def run_fuse(ws: Workspace, cfg: FuseConfig, force: bool = False, early: EarlyDecode | None = None) -> FuseResult:
    """Track and fuse the sequence into `ws`; skipped when done with the same config and input.

    `early`: the sequence's first frames already decoding (`EarlyDecode` of `open_sequence(cfg)`'s
    `selected_frames`), as the command starts it before importing this module."""
    try:
        return _run_fuse(ws, cfg, force, early)
    finally:
        if early is not None:
            early.stop()


def _run_fuse(ws: Workspace, cfg: FuseConfig, force: bool, early: EarlyDecode | None) -> FuseResult:
    seq = early.seq if early is not None else open_sequence(cfg)
    fp = seq.fingerprint()
    ws.bind_source("rgbd", cfg.rgbd, fp, force)
    inputs = {"rgbd": fp}
    with ws.run_stage(STAGE, cfg, inputs, force=force) as st:
        if st.skipped:
            log.info("fuse: up to date, skipped (use --force to redo)")
            return FuseResult(ws.trajectory_path, ws.scene_ply, ws.scene_obj, st.record.stats, skipped=True)
        times, world_from_cam, vol, stats = track_and_fuse(seq, cfg, early)
        with CallBudget(cfg.timeout_s, STAGE) as budget:
            mesh = budget.run("mesh extraction", vol.extract_mesh, cfg.mesh_weight_threshold)
        if len(mesh.faces) == 0:
            raise StageFailed("fuse: the fused volume holds no surface (check --depth-scale and --max-depth)")
        write_tum(ws.trajectory_path, times, world_from_cam)
        with atomic_path(ws.scene_ply) as tmp:
            write_ply(tmp, mesh.vertices, mesh.faces, mesh.rgba)
        with atomic_path(ws.scene_obj) as tmp:
            # trimesh's OBJ export took 2.6 CPU s for the fr1_rpy mesh, a compiled writer 0.13 s
            write_obj(tmp, mesh.vertices, mesh.faces, mesh.rgba[:, :3] / 255.0)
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
        self.K_opencv = seq.K_opencv
        self.vol = TSDFVolume(cfg.voxel_size, cfg.trunc_voxels, cfg.max_depth)
        # the model map: model_scale of the frame, but not under 160 px wide (a smaller map loses tracking)
        scale = min(1.0, max(cfg.model_scale, 160 / seq.width))
        self.wm, self.hm = round(seq.width * scale), round(seq.height * scale)
        # the finest level's step at most frame width / map width, rounded up: a small frame's map is the
        # frame's own size, and a sparser grid than that lost accuracy (tests/rgbd/test_integrate_behind.py)
        fine = min(cfg.icp.fine_step, max(1, math.ceil(seq.width / self.wm - 1e-6)))
        self.cfg = cfg if fine == cfg.icp.fine_step else replace(cfg, icp=replace(cfg.icp, fine_step=fine))
        sx, sy = self.wm / seq.width, self.hm / seq.height
        self.Km = seq.camera.scaled_by(sx, sy).K_opencv
        self.world_from_last: np.ndarray | None = None
        self._last_depth: np.ndarray | None = None  # the depth last fused, at world_from_last
        self._model = None  # (world_from_ref, vertices, normals) of the last raycast
        self._since_raycast = 0
        self._velocity = np.eye(4)  # prev_from_cam of the last tracked step
        self._fused_pose: np.ndarray | None = None  # world_from_cam of the last frame fused (or queued)
        self._skipped = 0  # tracked frames in a row left out of the volume
        self.skipped_fusions = 0
        self.reused_models = 0  # frames tracked against an earlier frame's map (`_reuse_model`)
        self._queued: tuple | None = None  # (tag, depth, rgb, world_from_cam) of the last tracked frame, unfused
        self._running: tuple | None = None  # (tag, thread, result box) of the integration running behind
        self.timing = {"icp_s": 0.0, "raycast_s": 0.0, "integrate_s": 0.0, "pyramid_s": 0.0, "integrate_wait_s": 0.0}

    def prepare(self, depth: np.ndarray) -> list:
        """The frame's ICP source pyramid (from the tracking depth); thread-safe, so the next frame's pyramid
        is built in the decode thread while this frame is tracked and fused (the numba kernels drop the GIL)."""
        t = time.perf_counter()
        src = source_pyramid(depth, self.K_opencv, self.cfg)
        self.timing["pyramid_s"] += time.perf_counter() - t  # only the decode thread writes this entry
        return src

    def step(
        self, rgb: np.ndarray, depth: np.ndarray, src: list | None = None, tag: str = ""
    ) -> tuple[np.ndarray | None, str]:
        """Track one frame and fuse it; returns (world_from_cam or None, failure reason).

        `src` is the frame's `prepare(depth)` when already built. When integrating behind, the frame is fused
        during the next step (or `finish`); `fusing` / `queued` then name it by `tag`."""
        if self.world_from_last is None:
            self._integrate(depth, rgb, np.eye(4))
            self.world_from_last, self._last_depth, self._fused_pose = np.eye(4), depth, np.eye(4)
            return np.eye(4), ""
        self._wait()  # the volume holds every tracked frame but the last one
        t = time.perf_counter()
        if self._model is None or (self._since_raycast >= self.cfg.model_every and not self._reuse_model()):
            ref = self.world_from_last
            # the rays start a little in front of what the last fused frame, seen from this very pose, read
            margin = RAY_MARGIN_TRUNC * self.cfg.trunc_voxels * self.cfg.voxel_size
            start = ray_starts(self._last_depth, self.wm, self.hm, margin, RAY_FILL_PX)
            span = RAY_SPAN_TRUNC * self.cfg.trunc_voxels * self.cfg.voxel_size
            model = self.vol.raycast_depth(self.Km, invert(ref), self.wm, self.hm, start=start, span=span)
            Vt = vertex_map(model, self.Km)
            self._model = (ref, Vt, normal_map(Vt))
            self._since_raycast = 0
        ref, Vt, Nt = self._model
        self._since_raycast += 1
        self._fuse_queued(wait=False)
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
        self.world_from_last, self._last_depth = world_from_cam, depth
        if self._skip_fusion(world_from_cam):
            self._skipped += 1
            self.skipped_fusions += 1
            return world_from_cam, ""
        self._skipped, self._fused_pose = 0, world_from_cam
        self._queued = (tag, depth, rgb, world_from_cam)
        if not self.cfg.integrate_behind:
            self._fuse_queued(wait=True)
        return world_from_cam, ""

    def _reuse_model(self) -> bool:
        """Whether this frame is tracked against the last map again, not a new one raycast at the last tracked
        pose: that pose barely moved from the map's (`FuseConfig.model_reuse_rotation_deg`,
        `model_reuse_translation`), so the new map would differ little, and the raycast is the largest part of
        a frame's CPU; at most `model_reuse_max` frames in a row, so the map lags the volume by little."""
        cfg = self.cfg
        if cfg.model_reuse_rotation_deg <= 0 and cfg.model_reuse_translation <= 0:
            return False
        if self._since_raycast > cfg.model_reuse_max:
            return False
        if _moved_past(self._model[0], self.world_from_last, cfg.model_reuse_rotation_deg, cfg.model_reuse_translation):
            return False
        self.reused_models += 1
        return True

    def _skip_fusion(self, world_from_cam: np.ndarray) -> bool:
        """Whether a tracked frame stays out of the volume: it barely moved from the last frame fused
        (`FuseConfig.integrate_min_rotation_deg`, `integrate_min_translation`)."""
        cfg = self.cfg
        if cfg.integrate_min_rotation_deg <= 0 and cfg.integrate_min_translation <= 0:
            return False
        if self._fused_pose is None or self._skipped >= cfg.integrate_max_skip:
            return False
        return not _moved_past(
            self._fused_pose, world_from_cam, cfg.integrate_min_rotation_deg, cfg.integrate_min_translation
        )

    @property
    def fusing(self) -> str | None:
        """The tag of the frame being fused behind, if any."""
        return self._running[0] if self._running is not None else None

    @property
    def queued(self) -> str | None:
        """The tag of the tracked frame not yet fused, if any."""
        return self._queued[0] if self._queued is not None else None

    def wait(self) -> None:
        """Wait for the integration running behind (its error is raised here)."""
        self._wait()

    def finish(self) -> None:
        """Fuse what is still queued or running; the volume then holds every tracked frame."""
        self._fuse_queued(wait=True)

    def _fuse_queued(self, wait: bool) -> None:
        """Start fusing the queued frame (on a thread of its own when integrating behind), wait if asked."""
        self._wait()
        if self._queued is not None:
            (tag, *job), self._queued = self._queued, None
            if not self.cfg.integrate_behind:
                self._integrate(*job)
            else:
                box: dict = {}
                # a daemon thread: one stuck in native code must not hold up the exit (the watchdog reports
                # it through the wait, which runs inside the frame's time budget)
                th = threading.Thread(target=self._integrate_into, args=(box, *job), name="integrate", daemon=True)
                th.start()
                self._running = (tag, th, box)
        if wait:
            self._wait()

    def _wait(self) -> None:
        if self._running is not None:
            t = time.perf_counter()
            (_, th, box), self._running = self._running, None
            th.join()
            self.timing["integrate_wait_s"] += time.perf_counter() - t
            if "error" in box:
                raise box["error"]

    def _integrate_into(self, box: dict, *job) -> None:
        try:
            self._integrate(*job)
        except BaseException as e:  # raised in the tracking thread by _wait
            box["error"] = e

    def _integrate(self, depth, rgb, world_from_cam) -> None:
        t = time.perf_counter()
        self.vol.integrate(depth, rgb, self.K_opencv, invert(world_from_cam))
        self.timing["integrate_s"] += time.perf_counter() - t  # one integration at a time


def _moved_past(a: np.ndarray, b: np.ndarray, degrees: float, metres: float) -> bool:
    """Whether pose b (4, 4) turned more than `degrees` or moved more than `metres` from pose a."""
    d = invert(a) @ b
    cos = np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return bool(np.degrees(np.arccos(cos)) > degrees or np.linalg.norm(d[:3, 3]) > metres)


def ray_starts(depth: np.ndarray, width: int, height: int, margin: float, fill: int = RAY_FILL_PX) -> np.ndarray:
    """(height, width) float32 start depths for the model raycast from the pose where `depth` (H, W) float32
    metres was fused: the nearest reading within 2 pixels (at the depth's size) less `margin` metres; where
    there is none, the nearest within `fill` pixels less `margin`; 0 (the ray's whole range) where neither.
    The raycast restarts a ray that begins behind a surface."""
    d = np.where(depth > 0, depth, np.float32(np.inf)).astype(np.float32)
    d = cv2.erode(d, np.ones((5, 5), np.uint8))  # min filter
    d = cv2.resize(d, (width, height), interpolation=cv2.INTER_NEAREST)
    if fill > 2:
        # a ray through a hole of the last frame marched its whole range (a fifth of the rays, two fifths
        # of the samples): start it in front of the nearest reading around the hole instead
        k = 2 * max(1, round(fill * width / depth.shape[1])) + 1
        wide = cv2.erode(d, np.ones((k, k), np.uint8))
        d = np.where(np.isfinite(d), d, wide)
    return np.where(np.isfinite(d), np.maximum(d - margin, 0), 0).astype(np.float32)


def track_and_fuse(seq: RGBDSequence, cfg: FuseConfig, early: EarlyDecode | None = None):
    """Run the tracker over the sequence: (times (N,), [world_from_cam or None], TSDFVolume, stats).

    `early`: the first frames decoding already (an `EarlyDecode` of this sequence's `selected_frames`)."""
    frames = selected_frames(seq, cfg)
    budget = CallBudget(cfg.timeout_s, STAGE)  # a frame that hangs stops the stage with its name
    times, poses, bad, lost = [], [], [], []
    t_read = 0.0
    read_timing = {"pyramid_s": 0.0}  # written by the decode thread only
    # the tracker first: with the decode thread started before it (its volume then imported Open3D meanwhile) one
    # test run ended in "dictionary changed size during iteration" (cause not found)
    tracker = Tracker(seq, cfg)
    cfg = tracker.cfg  # its ICP steps for this frame size
    t_start = time.perf_counter()
    # decode the next pairs and build their ICP pyramids while this one is tracked and fused
    with ThreadPoolExecutor(max_workers=1) as pool:
        ahead = deque(pool.submit(_read, seq, k, f, cfg, read_timing, early) for k, f in enumerate(frames[:READ_AHEAD]))
        for k, frame in enumerate(progress(frames, total=len(frames), desc="fuse", unit="frame")):
            times.append(frame.timestamp)
            t = time.perf_counter()
            rgb, depth, src, error = ahead.popleft().result()
            t_read += time.perf_counter() - t
            if k + READ_AHEAD < len(frames):
                j = k + READ_AHEAD
                ahead.append(pool.submit(_read, seq, j, frames[j], cfg, read_timing, early))
            if error:
                bad.append(error)
                poses.append(None)
                continue
            if tracker.fusing:  # its own budget, so that a fusion that hangs is named by its frame
                budget.run(f"fusing {tracker.fusing}", tracker.wait)
            what = f"frame {k + 1}/{len(frames)} ({frame.name})"
            world_from_cam, reason = budget.run(what, tracker.step, rgb, depth, src, what)
            if k == 1:
                _warm_mesh_behind()
            if world_from_cam is None:
                lost.append(f"{frame.name} ({reason})")
            poses.append(world_from_cam)
        if tracker.fusing:
            budget.run(f"fusing {tracker.fusing}", tracker.wait)
        if tracker.queued:
            budget.run(f"fusing {tracker.queued}", tracker.finish)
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
        "unfused": tracker.skipped_fusions,  # tracked frames left out of the volume (barely moved)
        "reused_maps": tracker.reused_models,  # frames tracked against the map of an earlier frame
        "skipped": len(bad),
        "fps": round(len(frames) / wall, 2),
        "wall_s": round(wall, 2),
        "read_wait_ms": round(1e3 * t_read / len(frames), 1),
        "raycast_ms": round(1e3 * tm["raycast_s"] / n, 1),
        "icp_ms": round(1e3 * tm["icp_s"] / n, 1),
        "integrate_ms": round(1e3 * tm["integrate_s"] / tracked, 1),  # on the worker when integrating behind
        "integrate_wait_ms": round(1e3 * tm["integrate_wait_s"] / n, 1),
        "pyramid_ms": round(1e3 * read_timing["pyramid_s"] / len(frames), 1),  # in the decode thread, overlapped
        "width": seq.width,
        "height": seq.height,
        "lost_frames": lost[:20],
        "skipped_frames": bad[:20],
    }
    return np.array(times), poses, tracker.vol, stats


def _warm_mesh_behind() -> None:
    """Load the mesh kernels (`tsdf.warm_mesh_kernels`) on a daemon thread; best effort: a failure there
    shows again, with its cause, at the real extraction."""

    def run():
        try:
            warm_mesh_kernels()
        except Exception as e:  # noqa: BLE001
            log.debug("mesh kernels not loaded ahead: %s", e)

    threading.Thread(target=run, name="warm-mesh", daemon=True).start()


def source_pyramid(depth: np.ndarray, K: np.ndarray, cfg: FuseConfig) -> list:
    """The ICP source pyramid (`icp.pyramid`) of a frame's depth (H, W) float32 metres seen with K (3, 3)."""
    td = tracking_depth(depth, cfg.bilateral)
    return pyramid(td, K, len(cfg.icp.iterations), cfg.icp.fine_step, cfg.icp.coarse_step, cfg.icp.coarsest_step)


def _read(seq: RGBDSequence, k: int, frame, cfg: FuseConfig, timing: dict, early: EarlyDecode | None) -> tuple:
    """(rgb, depth, ICP source pyramid, "") of frame k, or (None, None, None, error)."""
    try:
        rgb, depth = early.take(k) if early is not None and k < early.count else seq.read(frame)
    except FrameError as e:
        return None, None, None, str(e)
    t = time.perf_counter()
    src = source_pyramid(depth, seq.K_opencv, cfg)
    timing["pyramid_s"] += time.perf_counter() - t
    return rgb, depth, src, ""
