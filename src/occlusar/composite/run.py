"""The composite stage: a video, a pose per frame and the scene mesh -> the video with virtual objects.

`run_composite(cfg)` resolves what it reads once (`composite.inputs`: the workspace or a mesh alone, the
placements, the frames, the pose source, the camera), claims every output (`composite.outputs`), then, in
the workspace's "composite" stage, runs the frame loop `composite_frames`: per frame with a pose, the
virtual objects are drawn in colour and the scene mesh as a depth mask (`composite.frames`), with the
per-frame passes of `composite.passes` around that step, and the video (H.264, same size, frame count
and rate) is written, optionally with the visibility masks, the poses, the tracking states and a
side-by-side without/with occlusion handling. Outputs are written under temporary names and renamed into
place when the whole video is done. An RGB-D folder goes to `composite.rgbd`, occluded by its sensor depth.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..console import progress
from ..errors import InputError, StageFailed
from ..geometry import invert
from ..poses_io import write_tum
from ..render.threads import FrameWriters, InOrder, PosedFrames, PoseSource
from ..render.virtual import VirtualObject
from ..track.map import prefetch_tracking_map
from ..track.states import write_states
from ..video_io import FrameSink, PngFolder, is_rgbd_folder
from ..workspace import fingerprint_files
from .config import CompositeConfig, CompositeResult
from .frames import Tally, frame_setup, warn_out_of_scale
from .inputs import CompositeInputs, resolve_inputs
from .moving import resolve_moving
from .occluder import load_occluder
from .outputs import STAGE, claim_outputs, recorded_outputs, stage_config, written_list
from .pass_list import frame_passes
from .passes import FramePass, FrameState, PassRun

log = logging.getLogger(__name__)


def run_composite(cfg: CompositeConfig, renderer=None) -> CompositeResult:
    """Composite the virtual objects into every frame of `cfg.video`; see the module docstring.

    `renderer`: an `render.offscreen` renderer to draw with (tests); default: one made for the run.
    """
    if is_rgbd_folder(cfg.video):
        from . import rgbd  # its fuse record reader imports numba (rgbd.icp): only for an RGB-D folder

        return rgbd.run_rgbd_composite(cfg, renderer=renderer)
    if cfg.workspace is not None and cfg.poses_in is None:
        # the tracker's map and its descriptor index read while the objects and the rest load (the path:
        # `Workspace.tracking_map_path`, without making the folder; a map that turns out stale is rebuilt)
        prefetch_tracking_map(Path(cfg.workspace) / "tracking" / "map.npz")
    inputs = resolve_inputs(cfg)
    ws = inputs.ws
    resolve_moving(cfg, ws)  # a missing texture or a mesh without appearance fails before any work
    claim_outputs(ws, cfg, inputs.mesh_path)
    written = written_list(ws, STAGE, cfg)
    with ws.run_stage(
        STAGE,
        stage_config(cfg, inputs.target.placements),
        _fingerprints(cfg, inputs.mesh_path),
        force=cfg.force,
        merge_stats=("written",),
    ) as st:
        if st.skipped:
            log.info("composite: unchanged inputs and options, outputs kept (use --force to redo)")
            return _result(cfg, st.record.stats, skipped=True)
        stats = _composite(inputs, renderer)
        st.outputs = recorded_outputs(cfg)
        st.stats = {**stats, "written": written}
    return _result(cfg, stats)


def _composite(inputs: CompositeInputs, renderer) -> dict:
    """The stage's work: the pose source, the occluder, the frame loop, the states file; returns the stats."""
    cfg, ws = inputs.cfg, inputs.ws
    poses, camera = inputs.pose_source()
    occluder, faces_in = None, 0
    if cfg.occlusion:
        occluder, _, faces_in = load_occluder(ws, cfg.mesh, cfg.occluder_faces)
    stats = composite_frames(
        cfg,
        inputs.src,
        poses,
        camera.K_colmap,
        camera.dist_array,
        inputs.objects,
        occluder,
        renderer,
        frame_passes(inputs),
    )
    if occluder is not None:
        stats["occluder_faces"] = {"mesh": faces_in, "drawn": len(occluder.faces)}
    label, value = poses.summary(stats["frames"], stats["frames_with_pose"])
    stats["pose_summary"] = [label, value]
    if poses.stats():
        stats["tracking"] = poses.stats()
    stats["warnings"] = poses.warnings()
    for w in stats["warnings"]:
        log.warning("%s", w)
    if cfg.states is not None:
        write_states(cfg.states, poses.frames)
    return stats


def composite_frames(
    cfg: CompositeConfig,
    src,
    poses: PoseSource,
    K: np.ndarray,
    dist: np.ndarray | None,
    objects: list[VirtualObject],
    occluder,
    renderer=None,
    passes: list[FramePass] = (),
) -> dict:
    """The frame loop: composite every frame of `src` (video_io.FrameSource) and write cfg's outputs;
    returns the stats.

    K (3, 3): the video camera, COLMAP pixel convention; dist (k1, k2, p1, p2) or None; `occluder`: the
    scene mesh (trimesh) drawn as the depth mask, None without occlusion; `passes`: per-frame passes
    (`composite.passes`), run around each frame's compositing. Raises StageFailed, leaving no output,
    when no frame has a pose.
    """
    tally = Tally([o.name for o in objects])
    sec = tally.seconds
    times, world_from_cam = [], []
    with contextlib.ExitStack() as running:
        running.enter_context(_opencv_threads(1))
        # the reader thread first: decoding and tracking the first frames overlap the renderer's set-up
        posed = running.enter_context(PosedFrames(src, poses, sec))
        # Mesa's software rasteriser (llvmpipe, the renderer of a machine without a GPU) rasterises in the
        # drawing thread instead of handing tiles to threads of its own: the loop's reader and writer threads
        # keep the cores busy, and on 2 cores the hand-offs cost about a seventh of the run's CPU time
        # (composite of a 720p video, 300 frames: 23.9 against 27.8 CPU s). Read when the first GL context of
        # the process is made; a value set by the user is kept; no effect on a GPU driver.
        os.environ.setdefault("LP_NUM_THREADS", "0")
        for p in passes:  # while the renderer is made (`frame_setup` waits for `view.gl.prepare`'s)
            p.early(objects, occluder if cfg.occlusion else None, renderer is None)
        setup = frame_setup(cfg, K, dist, src.width, src.height, objects, occluder, renderer)
        occ = setup.occ
        running.callback(occ.close)
        if setup.warp is not None:
            log.info(
                "lens distortion %s: rendering a %dx%d pinhole canvas, warped per patch",
                np.round(dist, 5),
                *setup.warp.canvas_size,
            )
        if occluder is not None:
            warn_out_of_scale(objects, occ.object_hulls, np.asarray(occluder.bounds))
        step = setup.compositor(cfg, cfg.compare is not None, cfg.edge_refine)
        # the objects' depth is read back for the moving occluders' pass alone: where `--moving auto` turned it
        # off (a scene mesh without appearance) no pass reads it (0.7 ms a frame at 720p)
        step.objects_depth = step.objects_depth and any(p.name == "moving" for p in passes)
        t_start = time.perf_counter()
        for p in passes:
            p.start(PassRun(cfg, K, dist, src.width, src.height, objects, occluder, setup))
        with contextlib.ExitStack() as stack:
            out = stack.enter_context(FrameSink(cfg.output, src.fps, src.width, src.height, cfg.encoder_preset))
            cmp = (
                stack.enter_context(FrameSink(cfg.compare, src.fps, 2 * src.width, src.height, cfg.encoder_preset))
                if cfg.compare
                else None
            )
            masks = stack.enter_context(PngFolder(cfg.masks_dir, fast=True)) if cfg.masks_dir is not None else None
            writers = FrameWriters(out, cmp, masks, (src.height, src.width), sec)
            stack.callback(writers.close)  # runs before the sinks close
            # A frame's work after its renders (edge snapping, blending, the pipelined passes' `after`) runs in
            # a thread of its own: the renders stay in the thread that owns the GL context, and no thread of the
            # loop carries much more than the others (on a busy machine each gets about the same share of
            # the cores, so the busiest one sets the rate). A pass that is not pipelined keeps the blending and
            # its own `after`, and those of the passes before it, on the GL thread.
            loop = _PassLoop(passes, step, tally)
            finisher = InOrder(lambda frame: writers.submit(*loop.finish(frame)), "composite-finish")
            stack.callback(finisher.close)  # runs before the writers close
            for p in passes:
                stack.enter_context(p.outputs())
            bar = stack.enter_context(progress(total=src.count, desc="composite", unit="frame"))
            for i, ti, rgb, cfw in posed:
                times.append(ti)
                world_from_cam.append(None if cfw is None else invert(cfw))
                for rendered in loop.render(FrameState(i, ti, rgb, cfw)):
                    finisher.submit(rendered)
                tally.frames += 1
                bar.update(1)
                bar.set_postfix(lost=tally.lost)
            for rendered in loop.flush():
                finisher.submit(rendered)
            finisher.drain()
            writers.drain()
            first_frame_at, first_frame_cpu = writers.first_at or (time.time(), time.process_time())
            if tally.frames == 0:
                raise InputError(f"no frames decoded from {cfg.video}")
            if tally.lost == tally.frames:  # nothing to composite: no output (the temporaries go)
                raise StageFailed(poses.describe_failure(tally.frames))
            c = time.perf_counter()
        sec["encode"] += time.perf_counter() - c  # flushing the encoders on close
    camera = Camera.from_K(K, src.width, src.height, dist=dist)  # recorded with the poses, for `export`
    if cfg.poses_out is not None:
        write_tum(cfg.poses_out, np.array(times), world_from_cam, camera=camera)
    never = [k for k, v in tally.seen.items() if v == 0]
    for name in never:
        log.warning("virtual object %s is outside every frame (never reaches the image)", name)
    if tally.visible == 0 and not never:
        log.warning(
            "no virtual pixel is visible in any frame (hidden by the scene, or the camera inside "
            "an object: its inside is not drawn)"
        )
    wall = time.perf_counter() - t_start
    n = tally.frames
    started, start_clock = _process_start()
    stats = {
        "frames": n,
        "frames_with_pose": n - tally.lost,
        "lost_frames": tally.lost,
        "frames_with_objects_in_view": tally.in_view,
        "frames_with_visible_objects": tally.visible,
        "objects_never_in_view": never,
        "visible_virtual_px": tally.visible_px,
        "mean_roi_fraction": round(tally.roi_px / max(tally.in_view, 1) / (src.width * src.height), 4),
        "fps": round(n / wall, 2),
        "wall_s": round(wall, 3),
        "first_frame_s": round(first_frame_at - started, 3),
        "first_frame_clock": start_clock,
        "first_frame_cpu_s": round(first_frame_cpu, 3),  # CPU time of all threads until then: steadier under load
        "seconds": {k: round(v, 3) for k, v in sec.items()},
        "seconds_note": "decoding runs in a decoder thread (decode: the reader's wait for it), tracking in a "
        "reader thread, encode and write_masks in a writer thread, overlapping rendering and compositing",
        "depth_bias": asdict(setup.bias),
        "occlusion": cfg.occlusion,
        "occlusion_pass": ("depth-mask" if setup.one_pass else "depth-test") if cfg.occlusion else "none",
        "lens_distortion": None if setup.warp is None else [float(v) for v in setup.warp.dist],
        "camera": camera.to_json(),
    }
    if passes:
        stats["passes"] = {p.name: p.finish() for p in passes}
    return stats


@contextlib.contextmanager
def _opencv_threads(n: int):
    """OpenCV's own thread pool limited to `n` threads inside the block (the process-wide setting restored).

    The loop already runs its stages on threads of its own, which fill the cores; OpenCV's parallel loops
    inside one of them (the tracker's KLT and SIFT) only add hand-offs and spinning workers: more CPU time
    for the same poses."""
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def _process_start() -> tuple[float, str]:
    """When this process started (time.time() scale, within the kernel's 10 ms ticks), and from which clock.

    Linux ("proc"): the process's start after boot (/proc/self/stat) against the time since boot now
    (/proc/uptime), one clock. psutil's `create_time` ("psutil", elsewhere) adds the boot time instead, which
    the kernel gives in whole seconds and which drifts from the wall clock: on one machine it put a process
    started 0.05 s ago 0.81 s back."""
    try:
        with open("/proc/self/stat") as f:
            started = int(f.read().rsplit(")", 1)[1].split()[19]) / os.sysconf("SC_CLK_TCK")
        with open("/proc/uptime") as f:
            up = float(f.read().split()[0])
        return time.time() - (up - started), "proc"
    except (OSError, ValueError, IndexError):
        import psutil

        return psutil.Process().create_time(), "psutil"


class _PassLoop:
    """One frame through the passes and the compositing step, in two parts: `render` on the GL thread (the
    passes' `before`, the objects' renders, the passes' `render`; then, when a pass is not pipelined, the
    blending and the `after` hooks up to the last such pass), `finish` on the finisher thread (the rest).

    While a pipelined pass is not `ready` (still computing what its `render` needs, in a thread of its own)
    and every pass is pipelined, up to HOLD frames are rendered and held instead of waiting for it."""

    HOLD = 8

    def __init__(self, passes: list[FramePass], step, tally: Tally):
        self.passes, self.step, self.tally = list(passes), step, tally
        # passes[:gl] run `after` on the GL thread: every pass up to the last that is not pipelined
        self.gl = max((k + 1 for k, p in enumerate(self.passes) if not p.pipelined), default=0)
        self.held: list[FrameState] = []

    def render(self, frame: FrameState) -> list[tuple[FrameState, bool]]:
        """The GL thread's part of a frame: the frames ready for `finish` (this one, or none while held, or
        the held ones with it), each with whether it is blended already."""
        for p in self.passes:
            p.before(frame)
        frame.rendered = self.step.render(frame.cam_from_world, self.tally)
        self.held.append(frame)
        if not self.gl and len(self.held) < self.HOLD and not all(p.ready() for p in self.passes):
            return []
        return self.flush()

    def flush(self) -> list[tuple[FrameState, bool]]:
        """The held frames through the passes' `render` (and the GL thread's `after` hooks), in order."""
        out = []
        occ = getattr(self.step, "occ", None)
        for frame in self.held:
            if occ is not None and frame.rendered is not None and len(self.held) > 1:
                occ.latest = frame.rendered.latest  # this frame's renders, for its passes' `render` hooks
            for p in self.passes:
                p.render(frame)
            if self.gl:
                frame.out, frame.mask, frame.plain = self.step.finish(frame.rgb, frame.rendered, self.tally)
                for p in self.passes[: self.gl]:
                    p.after(frame)
            out.append((frame, bool(self.gl)))
        self.held = []
        return out

    def finish(self, rendered: tuple[FrameState, bool]) -> tuple:
        """The finisher's part of a frame from `render`: (frame, mask, plain) for the writers."""
        frame, blended = rendered
        if not blended:
            frame.out, frame.mask, frame.plain = self.step.finish(frame.rgb, frame.rendered, self.tally)
        for p in self.passes[self.gl :]:
            p.after(frame)
        frame.rendered = None  # the renders are not kept with the frame
        return frame.out, frame.mask, frame.plain


def _fingerprints(cfg: CompositeConfig, mesh_path: Path | None) -> dict:
    """The stage's input fingerprints: the video (its frames), the OBJs and what is beside them, the mesh,
    the poses file."""
    video = Path(cfg.video)
    files = sorted(video.iterdir()) if video.is_dir() else [video]
    objs = []
    for p in cfg.virtual:  # the OBJ and everything beside it (MTL, textures)
        objs += [f for f in Path(p).parent.iterdir() if f.is_file()]
    extra = [Path(cfg.poses_in)] if cfg.poses_in is not None and Path(cfg.poses_in).is_file() else []
    return {
        "video": fingerprint_files(files),
        "virtual": fingerprint_files(objs),
        "mesh": fingerprint_files([mesh_path] if mesh_path else []),
        "extra": fingerprint_files(extra),
    }


def _result(cfg: CompositeConfig, stats: dict, skipped: bool = False) -> CompositeResult:
    return CompositeResult(cfg.output, cfg.masks_dir, cfg.poses_out, cfg.compare, stats, skipped, cfg.states)
