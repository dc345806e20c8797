"""The composite stage: a video, a pose per frame and the scene mesh -> the video with virtual objects.

`run_composite(ws, cfg)` renders, per frame with a pose, the virtual objects in colour and the workspace's
scene mesh into depth only (`OcclusionRenderer`), draws the virtual pixels nearer than the scene
(default: the depth-mask path, `render_occluded` + `blend_patches`; or the depth-test path, `render` +
`composite_frame`), and writes the video (H.264, same size, frame count and rate), optionally the
visibility masks, the poses and a side-by-side without/with occlusion handling. Poses come from
`--poses-in` or the model tracker (occlusar.track); a camera with lens distortion renders onto a
pinhole canvas warped into the frame (`render.distortion`). Frames without a pose pass through
unchanged and are counted. Decoding and tracking run in a reader thread, encoding and mask PNGs in a
writer thread, so both overlap the rendering. Every output is written
under a temporary name and renamed into place only when the whole video is done.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..console import progress
from ..errors import InputError
from ..geometry import invert
from ..poses_io import read_tum, write_tum
from ..video_io import VIDEO_SUFFIXES, FrameSource, VideoWriter, open_frames
from ..workspace import Workspace, fingerprint_files
from .composite import DepthBias, OcclusionRenderer, blend_patches, composite_frame
from .virtual import Placement, VirtualObject, load_virtual

log = logging.getLogger(__name__)

STAGE = "composite"
TIMED = ("decode", "tracking", "rendering", "compositing", "encode", "write_masks")


@dataclass
class CompositeConfig:
    """Options of `occlusar composite`."""

    video: Path
    """Input video file or folder of frames."""
    virtual: list[Path]
    """OBJ files (MTL and textures beside them); coordinates are reconstruction coordinates."""
    output: Path
    """Output video (.mp4, ...) or, for any other name, a folder of PNG frames."""
    placements: list[Placement] = field(default_factory=list)
    """One placement per OBJ (composed on top of its own coordinates); empty = none."""
    masks_dir: Path | None = None
    """Write DIR/000000.png...: 8-bit, 255 where a virtual pixel is visible after occlusion."""
    poses_out: Path | None = None
    """Write the per-frame world_from_cam used (TUM format, nan = no pose)."""
    compare: Path | None = None
    """Write a side-by-side video: without occlusion handling | with it."""
    poses_in: Path | None = None
    """Use these poses (TUM world_from_cam, one line per frame, nan = lost) instead of tracking."""
    intrinsics: str | None = None
    """Video camera: a JSON file {"K": 3x3, "width", "height"} (or under "video"), or "fx,fy,cx,cy[,k1,k2,p1,p2]"
    (COLMAP pixel convention); default: the reconstruction's camera scaled to the frame size."""
    mesh: Path | None = None
    """Scene mesh to use as the occluder instead of the workspace's mesh/scene.ply."""
    occlusion: bool = True
    """False draws the virtual objects over everything (the no-occlusion baseline)."""
    depth_bias_rel: float = 0.005
    """Relative depth bias: virtual wins where Z_v < Z_real * (1 + rel) + abs (see render.composite)."""
    depth_bias_abs: float = 0.0
    """Absolute depth bias in world units (needs the depth-test pass)."""
    occlusion_pass: str = "depth-mask"
    """depth-mask: the scene drawn with the objects as a depth mask in one pass, GPU depth test per
    multisample (anti-aliased occlusion edges, coverage masks); depth-test: scene depth rendered in a
    second pass and compared per pixel (synthetic 720p: 1.6x the rendering time; edges follow one depth
    sample per pixel; needed for an absolute depth bias)."""
    fps: float = 30.0
    """Frame rate of a folder of frames."""
    occluder_faces: int = 60_000
    """The scene mesh is decimated (quadric) to at most this many triangles before it is drawn as the depth
    mask (0 = as it is). Synthetic 720p, 294k-face reconstruction, true poses: 120k / 60k / 30k faces cost
    19.8 / 14.7 / 12.2 ms of CPU a frame to render, for pooled IoU 0.9816 / 0.9813 / 0.9812 (all faces 0.9816)."""
    encoder_preset: str = "superfast"
    """libx264 preset of the output videos (CRF 18). At 720p here: veryfast 22 ms/frame, superfast 14 ms
    (files ~1.7x larger, same PSNR), ultrafast 8 ms (~3x larger)."""


@dataclass(frozen=True)
class CompositeResult:
    """Paths written and per-run statistics (frames, lost frames, timings)."""

    output: Path
    masks_dir: Path | None
    poses_out: Path | None
    compare: Path | None
    stats: dict


# ---- inputs -------------------------------------------------------------------------------------

def read_intrinsics_json(path: Path) -> tuple[np.ndarray, int, int, np.ndarray]:
    """K (3, 3), width, height, dist (4,) from {"K", "width", "height"[, "dist": k1,k2,p1,p2]}, or the same
    under "video" (the synth truth layout)."""
    try:
        d = json.loads(Path(path).read_text())
        d = d.get("video", d)
        K = np.asarray(d["K"], dtype=np.float64).reshape(3, 3)
        dist = np.zeros(4)
        given = np.asarray(d.get("dist", []), dtype=np.float64).ravel()[:4]
        dist[: len(given)] = given
        return K, int(d["width"]), int(d["height"]), dist
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise InputError(f"cannot read intrinsics {path}: expected JSON with K (3x3), width, height ({e})") from e


def _scaled_K(K: np.ndarray, w0: int, h0: int, w: int, h: int, src: str) -> np.ndarray:
    if (w0, h0) == (w, h):
        return K
    if abs(w / w0 - h / h0) > 0.01 * w / w0:
        raise InputError(f"{src} is for {w0}x{h0} but the video is {w}x{h} (another aspect ratio); "
                         "give the video's intrinsics with --intrinsics")
    return np.diag([w / w0, h / h0, 1.0]) @ K  # COLMAP's pixel convention (centre 0.5) scales exactly


def load_scene_mesh(ws: Workspace, override: Path | None):
    """The occluder mesh (trimesh.Trimesh): `override` or the workspace's mesh/scene.ply."""
    import trimesh

    path = Path(override) if override else ws.scene_ply
    if not path.is_file():
        if override:
            raise InputError(f"scene mesh {path} does not exist")
        raise InputError(f"workspace {ws.root} has no scene mesh ({path.relative_to(ws.root)}); "
                         "run `occlusar reconstruct` first, or pass --mesh")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:
        raise InputError(f"cannot load scene mesh {path}: {e.__class__.__name__}: {e}") from e
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(f"scene mesh {path} has no triangles")
    return mesh, path


def decimate_occluder(mesh, max_faces: int):
    """The occluder mesh (trimesh.Trimesh) with at most `max_faces` triangles (quadric decimation, Open3D).

    Depth-only drawing needs no more triangles than keep its silhouettes: a reconstruction's 300k faces
    cost llvmpipe several ms a 720p frame more than 60k, with nearly the same masks (see CompositeConfig).
    Returns `mesh` when it is small.
    """
    import open3d as o3d
    import trimesh

    if max_faces <= 0 or len(mesh.faces) <= max_faces:
        return mesh
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(mesh.vertices, np.float64)),
                                  o3d.utility.Vector3iVector(np.asarray(mesh.faces, np.int32)))
    d = m.simplify_quadric_decimation(int(max_faces))
    out = trimesh.Trimesh(np.asarray(d.vertices), np.asarray(d.triangles), process=False)
    log.info("occluder mesh decimated from %d to %d faces", len(mesh.faces), len(out.faces))
    return out


def cached_occluder(ws: Workspace, mesh, mesh_path: Path, max_faces: int):
    """`decimate_occluder(mesh, max_faces)`, kept in the workspace (`ws.occluder_path`) for the next run."""
    import trimesh

    if max_faces <= 0 or len(mesh.faces) <= max_faces:
        return mesh
    path = ws.occluder_path(mesh_path, max_faces)
    if path.is_file():
        try:
            cached = trimesh.load(str(path), force="mesh", process=False)
            if isinstance(cached, trimesh.Trimesh) and 0 < len(cached.faces) <= max_faces:
                return cached
        except Exception as e:  # a damaged cache is rebuilt
            log.warning("ignoring the cached occluder %s: %s", path, e)
    out = decimate_occluder(mesh, max_faces)
    path.parent.mkdir(parents=True, exist_ok=True)
    for old in path.parent.glob(f"occluder_{max_faces}_*.ply"):  # caches of earlier meshes
        old.unlink(missing_ok=True)
    with atomic_path(path) as tmp:
        out.export(str(tmp), file_type="ply")
    return out


def _check_writable(path: Path | None, what: str) -> None:
    if path is None:
        return
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        probe = path.parent / f".tmp-probe-{path.name}"
        probe.touch()
        probe.unlink()
    except OSError as e:
        raise InputError(f"cannot write {what} {path}: {e.strerror or e}") from e


def is_rgbd_folder(path: Path) -> bool:
    """An RGB-D sequence: a folder with depth.txt (TUM) or color/ and depth/ subfolders."""
    path = Path(path)
    return path.is_dir() and ((path / "depth.txt").is_file() or
                              ((path / "color").is_dir() and (path / "depth").is_dir()))


class _PoseSource:
    """cam_from_world per frame from a TUM file (world_from_cam per line) or from the tracker."""

    def __init__(self, ws: Workspace, cfg: CompositeConfig, src: FrameSource):
        self.tracker = None
        self.K = self.dist = None
        if cfg.poses_in is not None:
            _, wfc = read_tum(cfg.poses_in)
            if len(wfc) < src.count:
                raise InputError(f"{cfg.poses_in} has {len(wfc)} poses but the video has {src.count} frames")
            if len(wfc) > src.count:
                log.warning("%s has %d poses for %d frames; using the first %d", cfg.poses_in, len(wfc),
                            src.count, src.count)
            self.world_from_cam = wfc
        else:
            text = None
            if cfg.intrinsics is not None:  # the tracker takes fx,fy,cx,cy,k1,k2,p1,p2 text
                K, dist = _intrinsics_option(cfg.intrinsics, src)
                text = ",".join(f"{v:.9g}" for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2], *dist))
            self.tracker, self.K, self.dist = _make_tracker(ws, src, text)

    def cam_from_world(self, i: int, rgb: np.ndarray) -> np.ndarray | None:
        if self.tracker is None:
            if i >= len(self.world_from_cam):
                return None
            T = self.world_from_cam[i]
            return invert(T) if np.all(np.isfinite(T)) else None
        fp = self.tracker.process(rgb)
        return None if fp.cam_from_world is None else np.asarray(fp.cam_from_world, dtype=np.float64)


def _make_tracker(ws: Workspace, src: FrameSource, intrinsics: str | None):
    """The model tracker (occlusar.track) for this workspace and video, and its K (COLMAP convention)."""
    from ..track.map import load_tracking_map
    from ..track.run import frame_intrinsics
    from ..track.tracker import Tracker

    tmap = load_tracking_map(ws)
    K, dist = frame_intrinsics(tmap, src.width, src.height, intrinsics)
    return Tracker(tmap, K, src.width, src.height, None, dist), K, np.asarray(dist, dtype=np.float64)


def _intrinsics_option(value: str, src: FrameSource) -> tuple[np.ndarray, np.ndarray]:
    """--intrinsics: a JSON file (scaled to the frame size) or fx,fy,cx,cy[,k1,k2,p1,p2] text."""
    if Path(value).suffix.lower() == ".json" or Path(value).is_file():
        K, w, h, dist = read_intrinsics_json(Path(value))
        return _scaled_K(K, w, h, src.width, src.height, f"intrinsics {value}"), dist
    from ..track.run import parse_intrinsics

    return parse_intrinsics(str(value))


def _resolve_K(ws: Workspace, cfg: CompositeConfig, src: FrameSource,
               poses: _PoseSource) -> tuple[np.ndarray, np.ndarray]:
    """The video camera: K (3, 3), COLMAP pixel convention (the renderer's), and dist (k1, k2, p1, p2)."""
    if poses.K is not None:
        return poses.K, poses.dist
    if cfg.intrinsics is not None:
        return _intrinsics_option(cfg.intrinsics, src)
    if ws.sparse_dir.is_dir():
        from ..sfm.colmap_adapter import read_model
        from ..track.map import dist_from_colmap

        cam = next(iter(read_model(ws.sparse_dir).cameras.values()))
        log.info("video intrinsics: the photos' camera (%s) scaled to %dx%d", cam.model, src.width, src.height)
        K = _scaled_K(np.asarray(cam.K), cam.width, cam.height, src.width, src.height,
                      f"the workspace camera ({ws.sparse_dir})")
        return K, np.asarray(dist_from_colmap(cam.model, np.asarray(cam.params)), dtype=np.float64)
    raise InputError("no intrinsics for the video: pass --intrinsics (JSON with K, width, height; or fx,fy,cx,cy)")


def load_objects(cfg: CompositeConfig) -> list[VirtualObject]:
    if not cfg.virtual:
        raise InputError("no virtual object: give at least one --virtual OBJ")
    placements = cfg.placements or [Placement()] * len(cfg.virtual)
    if len(placements) != len(cfg.virtual):
        raise InputError(f"{len(placements)} placements for {len(cfg.virtual)} --virtual objects")
    return [load_virtual(p, pl) for p, pl in zip(cfg.virtual, placements)]


def _inputs(cfg: CompositeConfig, mesh_path: Path | None) -> dict:
    video = Path(cfg.video)
    files = sorted(video.iterdir()) if video.is_dir() else [video]
    objs = []
    for p in cfg.virtual:  # the OBJ and everything beside it (MTL, textures)
        objs += [f for f in Path(p).parent.iterdir() if f.is_file()]
    extra = [Path(p) for p in (cfg.poses_in, cfg.intrinsics) if p is not None and Path(p).is_file()]
    return {"video": fingerprint_files(files), "virtual": fingerprint_files(objs),
            "mesh": fingerprint_files([mesh_path] if mesh_path else []), "extra": fingerprint_files(extra)}


# ---- outputs ------------------------------------------------------------------------------------

class _FrameSink:
    """A video file (VideoWriter) or a folder of PNG frames written atomically."""

    def __init__(self, stack: contextlib.ExitStack, path: Path, fps: float, width: int, height: int,
                 preset: str = "superfast"):
        self.video = Path(path).suffix.lower() in VIDEO_SUFFIXES
        if self.video:
            self.writer = stack.enter_context(VideoWriter(path, fps, width, height, preset=preset))
        else:
            self.folder = stack.enter_context(atomic_path(path))
            self.folder.mkdir(parents=True)
        self.n = 0

    def write(self, rgb: np.ndarray) -> None:
        import cv2

        if self.video:
            self.writer.write(rgb)
        else:
            cv2.imwrite(str(self.folder / f"{self.n:06d}.png"), rgb[..., ::-1])
        self.n += 1


def _write_mask(folder: Path, i: int, mask: np.ndarray) -> None:
    import cv2

    # 8-bit grey, no row filter, run-length zlib: a 720p mask in ~4 ms and ~2 KB (default filters: 7.5 ms, 6 KB)
    cv2.imwrite(str(folder / f"{i:06d}.png"), mask, [cv2.IMWRITE_PNG_COMPRESSION, 1,
                                                      cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE,
                                                      cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE])


# ---- the stage ----------------------------------------------------------------------------------

def run_composite(ws: Workspace, cfg: CompositeConfig, force: bool = False, renderer=None) -> CompositeResult:
    """Composite the virtual objects into every frame of `cfg.video`; see the module docstring."""
    src = open_frames(cfg.video, cfg.fps)
    objects = load_objects(cfg)
    mesh, mesh_path = load_scene_mesh(ws, cfg.mesh) if cfg.occlusion else (None, None)  # no occluder needed
    for p, what in ((cfg.output, "output"), (cfg.masks_dir, "masks folder"), (cfg.poses_out, "poses file"),
                    (cfg.compare, "comparison video")):
        _check_writable(p, what)
    inputs = _inputs(cfg, mesh_path)
    if not force and ws.is_done(STAGE, cfg, inputs):
        rec = ws.stage(STAGE)
        log.info("composite: unchanged inputs and options, outputs kept (use --force to redo)")
        return CompositeResult(cfg.output, cfg.masks_dir, cfg.poses_out, cfg.compare, rec.stats)
    poses = _PoseSource(ws, cfg, src)
    K, dist = _resolve_K(ws, cfg, src, poses)
    t0 = ws.begin(STAGE, cfg, inputs)
    try:
        faces_in = 0 if mesh is None else len(mesh.faces)
        if mesh is not None:
            mesh = cached_occluder(ws, mesh, mesh_path, cfg.occluder_faces)
        stats = _composite_loop(cfg, src, poses, K, dist, objects, mesh, renderer)
        if mesh is not None:
            stats["occluder_faces"] = {"mesh": faces_in, "drawn": len(mesh.faces)}
    except BaseException as e:
        ws.fail(STAGE, t0, f"{e.__class__.__name__}: {e}")
        raise
    outputs = {"output": cfg.output.resolve()}
    for k in ("masks_dir", "poses_out", "compare"):
        if getattr(cfg, k) is not None:
            outputs[k] = Path(getattr(cfg, k)).resolve()
    ws.finish(STAGE, t0, outputs=outputs, stats=stats)
    return CompositeResult(cfg.output, cfg.masks_dir, cfg.poses_out, cfg.compare, stats)


@dataclass
class _Tally:
    """Counters and timings of one run."""

    names: list[str]
    frames: int = 0
    lost: int = 0
    in_view: int = 0
    roi_px: int = 0
    visible_px: int = 0
    seen: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=lambda: dict.fromkeys(TIMED, 0.0))

    def __post_init__(self):
        self.seen = dict.fromkeys(self.names, 0)


class _FrameCompositor:
    """One frame: the composited frame, its mask (None = nothing drawn) and, if asked, the no-occlusion frame."""

    def __init__(self, occ: OcclusionRenderer, bias: DepthBias, one_pass: bool, occlusion: bool, want_plain: bool,
                 warp=None):
        self.occ, self.bias, self.one_pass, self.occlusion, self.want_plain = occ, bias, one_pass, occlusion, want_plain
        self.warp = warp

    def _patches(self, cfw: np.ndarray, occlusion: bool) -> list:
        patches = self.occ.render_occluded(cfw, self.bias.rel, occlusion=occlusion)
        if self.warp is not None:
            patches = [q for q in (self.warp.warp(p) for p in patches) if q is not None]
        return patches

    def __call__(self, rgb: np.ndarray, cfw: np.ndarray | None, tally: _Tally):
        sec = tally.seconds
        if cfw is None:
            tally.lost += 1
            return rgb, None, rgb
        c = time.perf_counter()
        plain_layers = plain_patches = None
        if self.one_pass:
            patches = self._patches(cfw, self.occlusion)
            if patches and self.want_plain:
                plain_patches = self._patches(cfw, False)
        else:
            layers = plain_layers = self.occ.render(cfw, occlusion=self.occlusion)
            patches = [layers] if layers is not None else []
        sec["rendering"] += time.perf_counter() - c
        if not patches:
            return rgb, None, rgb
        c = time.perf_counter()
        tally.in_view += 1
        for name in patches[0].in_view:
            tally.seen[name] += 1
        if self.one_pass:
            frame, mask = blend_patches(rgb, patches)
        else:
            frame, mask = composite_frame(rgb, layers.rgb, layers.depth, layers.real_depth, self.bias,
                                          layers.alpha, layers.roi)
        plain = None
        if plain_patches is not None:
            plain = blend_patches(rgb, plain_patches)[0]
        elif self.want_plain:
            plain = composite_frame(rgb, plain_layers.rgb, plain_layers.depth, None, self.bias, plain_layers.alpha,
                                    plain_layers.roi)[0]
        tally.roi_px += sum((p.roi[2] - p.roi[0]) * (p.roi[3] - p.roi[1]) for p in patches)
        tally.visible_px += int(np.count_nonzero(mask))
        sec["compositing"] += time.perf_counter() - c
        return frame, mask, plain


class _Writers:
    """The output, comparison and mask writers, fed in order from one background thread.

    Encoding (PyAV/libx264) and PNG writing release the GIL, so they overlap the next frame's
    rendering; at most `depth` frames wait. An error in the thread is raised at the next `submit`.
    """

    def __init__(self, stack: contextlib.ExitStack, cfg: CompositeConfig, src: FrameSource, tally: _Tally,
                 depth: int = 3):
        from collections import deque
        from concurrent.futures import ThreadPoolExecutor

        self.out = _FrameSink(stack, cfg.output, src.fps, src.width, src.height, cfg.encoder_preset)
        self.cmp = (_FrameSink(stack, cfg.compare, src.fps, 2 * src.width, src.height, cfg.encoder_preset)
                    if cfg.compare else None)
        self.masks = None
        if cfg.masks_dir is not None:
            self.masks = stack.enter_context(atomic_path(cfg.masks_dir))
            self.masks.mkdir(parents=True)
        self.shape, self.tally, self.depth = (src.height, src.width), tally, depth
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="composite-writer")
        stack.callback(self.pool.shutdown, wait=True, cancel_futures=True)  # runs before the sinks close
        self.pending = deque()

    def _write(self, i: int, frame, mask, plain) -> None:
        sec = self.tally.seconds
        c = time.perf_counter()
        self.out.write(frame)
        if self.cmp is not None:
            self.cmp.write(np.concatenate([plain, frame], axis=1))
        sec["encode"] += time.perf_counter() - c
        if self.masks is not None:
            c = time.perf_counter()
            _write_mask(self.masks, i, mask if mask is not None else np.zeros(self.shape, np.uint8))
            sec["write_masks"] += time.perf_counter() - c

    def submit(self, i: int, frame, mask, plain) -> None:
        self.pending.append(self.pool.submit(self._write, i, frame, mask, plain))
        while len(self.pending) > self.depth or (self.pending and self.pending[0].done()):
            self.pending.popleft().result()

    def drain(self) -> None:
        while self.pending:
            self.pending.popleft().result()


class _PosedFrames:
    """Decoded frames with their poses, (i, time, rgb, cam_from_world | None), from a reader thread.

    Decoding and tracking (OpenCV and PyAV release the GIL) of the next frames overlap the rendering of
    this one; at most `depth` frames wait. Iterate inside `with`: leaving it stops the thread. An error
    in the thread is raised by the iteration.
    """

    _END = object()

    def __init__(self, src: FrameSource, poses: "_PoseSource", seconds: dict, depth: int = 2):
        import queue
        import threading

        self.src, self.poses, self.seconds = src, poses, seconds
        self.queue: queue.Queue = queue.Queue(maxsize=depth)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="composite-reader", daemon=True)

    def _put(self, item) -> bool:
        import queue

        while not self.stop.is_set():
            try:
                self.queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _run(self) -> None:
        sec = self.seconds
        try:
            frames = iter(self.src.frames())
            while not self.stop.is_set():
                c = time.perf_counter()
                item = next(frames, None)
                sec["decode"] += time.perf_counter() - c
                if item is None:
                    break
                i, ti, rgb = item
                c = time.perf_counter()
                cfw = self.poses.cam_from_world(i, rgb)
                sec["tracking"] += time.perf_counter() - c
                if not self._put((i, ti, rgb, cfw)):
                    return
        except BaseException as e:  # handed to the consumer
            self._put(e)
            return
        self._put(self._END)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()

    def __iter__(self):
        while True:
            item = self.queue.get()
            if item is self._END:
                return
            if isinstance(item, BaseException):
                raise item
            yield item


def _occlusion_path(cfg: CompositeConfig, bias: DepthBias, distorted: bool) -> bool:
    """True for the depth-mask path (render_occluded), False for the depth-test path (render)."""
    if cfg.occlusion_pass not in ("depth-mask", "depth-test"):
        raise InputError(f"unknown occlusion pass {cfg.occlusion_pass!r}: choose depth-mask or depth-test")
    if distorted:
        if cfg.occlusion_pass == "depth-test" or bias.abs_m != 0.0:
            log.warning("lens distortion is handled by the depth-mask pass only (relative bias); using it")
        return True
    if cfg.occlusion and cfg.occlusion_pass == "depth-mask" and bias.abs_m != 0.0:
        log.info("an absolute depth bias needs the depth-test pass; using it")
    return not cfg.occlusion or (cfg.occlusion_pass == "depth-mask" and bias.abs_m == 0.0)


def _composite_loop(cfg: CompositeConfig, src: FrameSource, poses: _PoseSource, K: np.ndarray, dist: np.ndarray,
                    objects: list[VirtualObject], mesh, renderer) -> dict:
    bias = DepthBias(cfg.depth_bias_abs, cfg.depth_bias_rel)
    warp = None
    if dist is not None and np.any(np.abs(dist) > 1e-6):
        from .distortion import LensWarp

        warp = LensWarp(K, dist, src.width, src.height)
        log.info("lens distortion %s: rendering a %dx%d pinhole canvas, warped per patch",
                 np.round(dist, 5), *warp.canvas_size)
    one_pass = _occlusion_path(cfg, bias, warp is not None)
    rK, (rw, rh) = (K, (src.width, src.height)) if warp is None else (warp.canvas_K, warp.canvas_size)
    occ = OcclusionRenderer(rK, rw, rh, objects, mesh if cfg.occlusion else None, renderer)
    tally = _Tally([o.name for o in objects])
    sec = tally.seconds
    step = _FrameCompositor(occ, bias, one_pass, cfg.occlusion, cfg.compare is not None, warp)
    times, world_from_cam = [], []
    t_start = time.perf_counter()
    try:
        with contextlib.ExitStack() as stack:
            writers = _Writers(stack, cfg, src, tally)
            posed = stack.enter_context(_PosedFrames(src, poses, sec))
            bar = stack.enter_context(progress(total=src.count, desc="composite", unit="frame"))
            for i, ti, rgb, cfw in posed:
                times.append(ti)
                world_from_cam.append(None if cfw is None else invert(cfw))
                writers.submit(i, *step(rgb, cfw, tally))
                tally.frames += 1
                bar.update(1)
                bar.set_postfix(lost=tally.lost)
            writers.drain()
            if tally.frames == 0:
                raise InputError(f"no frames decoded from {cfg.video}")
            c = time.perf_counter()
        sec["encode"] += time.perf_counter() - c  # flushing the encoders on close
    finally:
        occ.close()
    if cfg.poses_out is not None:
        write_tum(cfg.poses_out, np.array(times), world_from_cam)
    never = [k for k, v in tally.seen.items() if v == 0]
    for name in never:
        log.warning("virtual object %s is outside every frame (never reaches the image)", name)
    wall = time.perf_counter() - t_start
    n = tally.frames
    return {"frames": n, "lost_frames": tally.lost, "frames_with_objects_in_view": tally.in_view,
            "objects_never_in_view": never, "visible_virtual_px": tally.visible_px,
            "mean_roi_fraction": round(tally.roi_px / max(tally.in_view, 1) / (src.width * src.height), 4),
            "fps": round(n / wall, 2), "wall_s": round(wall, 3),
            "seconds": {k: round(v, 3) for k, v in sec.items()},
            "seconds_note": "decode and tracking run in a reader thread, encode and write_masks in a writer thread, "
                            "overlapping rendering and compositing",
            "depth_bias": asdict(bias), "occlusion": cfg.occlusion,
            "occlusion_pass": ("depth-mask" if one_pass else "depth-test") if cfg.occlusion else "none",
            "lens_distortion": None if warp is None else [float(v) for v in warp.dist]}
