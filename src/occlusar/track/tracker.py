"""The frame-by-frame model tracker: KLT tracking of map points, PnP, SIFT relocalisation against the map.

Per frame: predict the pose from the last two (constant velocity), follow the tracked 2D-3D correspondences
with pyramidal KLT (forward-backward checked, seeded by the prediction), solve PnP with RANSAC and refine
it (Levenberg-Marquardt on the inliers). Every `refresh_every` frames, or when few tracks are left, SIFT
features of the frame are matched to the map and gated by the current pose, which re-anchors the tracks to
the map (no drift) and replenishes them. When tracking fails, the frame is relocalised from scratch against
all map descriptors. A pose that fails the quality checks (inliers, reprojection error, jump from the
prediction) is not reported: the frame is "lost".

With the scene mesh (`mesh=`), the map grows along the video: where tracks are missing, new corners are
detected and lifted onto the mesh at the frame's pose (`track.lifting`, depth discontinuities rejected).
A lifted point is a candidate, tracked by KLT but kept out of PnP, until it has reprojected within
`lift_px` of its track in `lift_confirm` consecutive later frames; then it is a map point like the
others. Lifted points are mesh-anchored (ray hits, not triangulated from the video), so the pose stays
PnP against the model and cannot drift the way visual odometry does.

Each frame also gets a state (`track.states`): TRACKED, LIMITED (few or bunched inliers, or a pose
predicted over a short dropout when `coast_frames` > 0) or LOST.

Pixel coordinates inside this module are OpenCV's (top-left pixel centre = 0), as cv2's KLT and PnP
use them; the tracker's `Camera` hands out the matching K (`Camera.K_opencv`).
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera, opencv_from_colmap_px
from ..geometry import camera_center, invert, rotation_error_deg
from ..thread_names import name_native
from ..view.raycast import MeshCaster
from .features import MapMatcher, detect_sift, detect_sift_gray, map_matcher, match_to_map, pairs_within, to_gray
from .lifting import LiftConfig, lift_points
from .map import TrackingMap, point_errors
from .median import median
from .pnp import PnPSolution, project, solve_pnp
from .smoothing import PoseSmoother
from .states import LOST as STATE_LOST
from .states import StateConfig, frame_state, percentiles_10_90, spread_fraction

log = logging.getLogger(__name__)


@dataclass
class TrackerConfig:
    """Options of the model tracker (pixel values are in the video frame's pixels)."""

    max_tracks: int = 200
    """KLT tracks kept per frame (spread over a grid). 300 before the refreshes replaced the tracks
    (`refresh_replace`): with fewer, the fresh SIFT positions make more of each frame's tracks (they go
    first into a full cell), and KLT and PnP cost less, which pays for refreshing every 8 frames."""
    min_tracks: int = 80
    """Fewer tracked inliers than this triggers a SIFT refresh against the map."""
    refresh_every: int = 8
    """Re-anchor the tracks to the map with SIFT at least every this many frames (0 = only when weak). A
    track's position drifts from its map point's as the view changes (KLT follows the texture, the map point
    is where SIFT found the blob in the photos): on a 720p generator video the fresh SIFT position differs
    from the tracked one by 0.23 px median after 7 frames, 0.47 after 17 and 0.6-0.9 after 20-32, so the pose
    drifts between refreshes (mean image error from 0.3 to 1.2 px within 13 frames at 15)."""
    refresh_every_healthy: int = 8
    """... or every this many while the tracks are healthy: at least `healthy_tracks` of `max_tracks` inliers
    spread over at least `healthy_spread` of the frame. On the generator's 720p sweep (300 frames, 3 RNG
    seeds, `benchmarks/track_speed.py --clock cpu --seeds 3`, with 15 and 300 tracks) 30 saved 2.0 of 16.5
    CPU ms a frame (10 SIFT detections instead of 19) but the rotation error median spread over
    0.012-0.027 deg against 0.014-0.017, position 1.40 against 1.13 mm. 12 (200 tracks, refreshes replacing
    them): on the composite's 300-frame 720p sweep 24 refreshes instead of 37, the tracker 20.1 -> 15.6
    thread-CPU ms a frame, rotation error median 0.0174 -> 0.0170 deg, but end to end at 720p
    (`benchmarks/composite_e2e.py --video-size 1280x720 --only reconstructed_mesh_tracked --moving off`) the
    boundary IoU fell on every scene scored, seed 0 0.8401 -> 0.8389, 23 0.8500 -> 0.8412, 67 0.8436 ->
    0.8340, 73 0.8175 -> 0.7968 (mean pose error 0.172 -> 0.230, 0.272 -> 0.319, 0.188 -> 0.215, 0.289 ->
    0.350 px): the drift between refreshes shows."""
    healthy_tracks: float = 0.7
    healthy_spread: float = 0.3
    sift_features: int = 1500
    """SIFT features detected per relocalisation (refreshes detect 800)."""
    sift_max_side: int = 960
    """Frames are downscaled to this many pixels (longer side) for relocalisation SIFT."""
    refresh_max_side: int = 480
    """... and to this many for refresh SIFT, which is matched guided by the pose (OpenCV's SIFT doubles it)."""
    guided_radius_px: float = 6.0
    """A refresh match must lie this close to the point's projection by the current pose."""
    max_desc_dist: float = 300.0
    """Largest descriptor distance (uint8 RootSIFT, norm 512) of a guided match."""
    ratio: float = 0.8
    """Lowe ratio for descriptor matches."""
    reproj_px: float = 3.0
    """RANSAC inlier threshold for tracked points (relocalisation uses 1.5x)."""
    max_rms_px: float = 2.0
    """A pose whose inlier RMS reprojection error exceeds this is rejected."""
    min_inliers_track: int = 15
    """Fewest inliers for a tracked pose."""
    min_inliers_reloc: int = 30
    """Fewest inliers for a relocalised pose (stricter: matches come from the whole map)."""
    min_inlier_ratio_reloc: float = 0.2
    """Fewest inliers among the descriptor matches for a relocalised pose."""
    max_jump_deg: float = 15.0
    """Largest rotation from the predicted pose in one frame."""
    max_jump_frac: float = 0.25
    """Largest camera displacement from the prediction, as a fraction of the median scene depth."""
    strong_reloc_inliers: int = 50
    """A relocalisation with this many inliers is trusted even when it jumps from the prediction."""
    klt_win: int = 21
    klt_levels: int = 3
    """Pyramid levels above the full-size frame; on a downscaled frame (`klt_max_side`) fewer, so that the
    coarsest level keeps the same scale (the same reach for a motion the prediction missed)."""
    klt_iters: int = 30
    klt_eps: float = 0.01
    """KLT stops per level after `klt_iters` iterations or a step under `klt_eps` pixels."""
    klt_back_levels: int = 0
    """Pyramid levels of the backward (consistency) KLT, at full size (also when `klt_refine` follows the
    tracks on a downscaled frame). It starts at the known answer, so no level above the frame is needed: a
    level there only cost CPU for the same poses (docs/tracking.md, fourteenth round)."""
    klt_max_side: int = 640
    """KLT follows the tracks on the frame downscaled to this many pixels (longer side), but at most halved
    (the first pyramid level); 0 = full size throughout. With `klt_refine` each is then refined at full size."""
    klt_refine: bool = True
    """On a downscaled frame, follow the tracks there with a window of the same reach in the scene
    (`klt_win` scaled), refine each at full size (one level, `klt_win`, from the downscaled answer; one that
    moves `fb_px` or more from it found another basin and is dropped), and check them backward at full size:
    the full-size fixed point without the full-size pyramid's coarse levels. 720p, the generator's 300-frame sweep
    against its sparse map: KLT 9.6-10.0 -> 7.6-8.4 thread-CPU ms a frame, rotation error median 0.0209 ->
    0.0186 deg; end to end against reconstructed meshes (`benchmarks/composite_e2e.py --video-size 1280x720
    --only reconstructed_mesh_tracked --moving off`) pooled / boundary IoU and mean pose error seed 0
    0.9891 / 0.8381, 0.195 px -> 0.9892 / 0.8400, 0.182 px; seed 23 0.9871 / 0.8222, 0.414 px -> 0.9871 /
    0.8221, 0.407 px; held-out seed 41 0.9822 / 0.7521, 0.511 px -> 0.9824 / 0.7551, 0.501 px. Without the
    refinement the downscaled answer is kept: cheaper, but it nearly doubled the pose error end to end on 2
    of 3 scenes (0.42 -> 0.72 and 0.48 -> 0.81 px mean image displacement, boundary IoU -0.04)."""
    fb_px: float = 1.0
    """Forward-backward KLT consistency threshold."""
    refresh_replace: bool = True
    """At a refresh, a tracked point that SIFT matches again takes the fresh SIFT position (see
    `refresh_every`); off, the tracked position is kept and SIFT only adds untracked points, so a refresh
    corrects little. With `max_tracks` 200 and `refresh_every` 8 (from 300 and 15), end to end at 720p
    (`benchmarks/composite_e2e.py --video-size 1280x720 --only reconstructed_mesh_tracked --moving off`)
    the mean pose error on the hardest generator scene went 0.501 -> 0.275 px (boundary IoU 0.755 ->
    0.799); the figures of every scene and the tracker's CPU are in docs/tracking.md."""
    ransac_iters: int = 1000
    robust_px: float = 1.0
    """Scale (px) of a last Huber-weighted refinement of each pose on its inliers (`pnp.refine_robust`);
    0 = plain least squares."""
    point_sigma_px: float = 0.5
    """With > 0, that last refinement weighs each map point by 1 / sigma^2, sigma^2 = point_sigma_px^2 + (its
    mean reprojection error in the photos, in video pixels)^2: points the photos triangulated badly count
    less (`map.point_errors`; on the generator's 720p video a track's error against the true pose grows
    from 0.73 px median for points under 0.2 photo px to 1.85 px over 0.7); 0 = all equal. With
    `robust_px` 1.0, rotation error median 0.029 -> 0.021 deg and the composite's boundary IoU 0.750 ->
    0.759 (mean of 3 RANSAC seeds, `benchmarks/composite_e2e.py --seed`)."""
    smooth: bool = False
    """Smooth the reported poses (adaptive alpha-beta filter: no lag at constant velocity); the tracker's
    own state stays unsmoothed."""
    lift: bool = True
    """Lift new corners onto the scene mesh where tracks are missing (needs the mesh; see the module doc)."""
    lift_below: float = 0.5
    """Lift only while tracks + candidates number fewer than this fraction of `max_tracks`, or cover less
    than `lift_spread` of the frame (a well-covered view costs nothing, and KLT never follows more than
    `max_tracks` points)."""
    lift_spread: float = 0.16
    """... (fraction of the frame inside the tracks' 10-90 percentile box, `states.spread_fraction`)."""
    lift_warn: float = 0.65
    """Below this fraction of `max_tracks` (or of the spread in proportion), the mesh is read in the
    background, so that it is ready when lifting starts."""
    lift_every: int = 3
    """... and at most every this many frames."""
    lift_new: int = 120
    """Corners detected per lifting round (Shi-Tomasi, away from the existing tracks)."""
    lift_min_dist_px: float = 12.0
    """New corners keep this distance from each other and from existing tracks."""
    lift_detect_side: int = 640
    """Corners to lift are detected on the frame downscaled to this many pixels (longer side)."""
    lift_confirm: int = 3
    """Consecutive later frames a lifted point must reproject within `lift_px` before PnP uses it."""
    lift_px: float = 1.5
    """Reprojection tolerance of a candidate by the frame's pose, in pixels of a frame 640 pixels wide
    (scaled with the frame's longer side, so the same angle at any size)."""
    lift_use_below: int = 60
    """PnP uses lifted points only while fewer of the map's own points than this are tracked (the map's
    points come from SfM over all photos; a lifted point carries the error of the pose it was lifted at)."""
    lifting: LiftConfig = field(default_factory=LiftConfig)
    coast_frames: int = 0
    """Report the constant-velocity prediction as a LIMITED pose for up to this many frames when tracking
    fails (0: such frames are lost)."""
    states: StateConfig = field(default_factory=StateConfig)


@dataclass(frozen=True)
class FramePose:
    """The tracker's answer for one frame.

    cam_from_world : (4, 4) float64 in the reconstruction's frame (OpenCV camera axes), or None when lost
    status : "tracked" | "relocalised" | "predicted" | "lost"
    confidence : 0..1 (inlier ratio x inlier count x reprojection quality)
    n_inliers : PnP inliers; reproj_err : their RMS reprojection error (px)
    state : "TRACKED" | "LIMITED" | "LOST" (track.states); spread : fraction of the frame the inliers cover
    n_lifted : inliers that are points lifted onto the mesh during this video
    """

    cam_from_world: np.ndarray | None
    status: str
    confidence: float = 0.0
    n_inliers: int = 0
    reproj_err: float = float("nan")
    state: str = STATE_LOST
    spread: float = 0.0
    n_lifted: int = 0

    @property
    def world_from_cam(self) -> np.ndarray | None:
        return None if self.cam_from_world is None else invert(self.cam_from_world)


LOST = FramePose(None, "lost")


class Tracker:
    """Tracks a camera through video frames against a TrackingMap.

    camera : the video frames' camera, its size the frame size (see `run.frame_camera`).
    mesh : the scene mesh in the map's frame (a `view.raycast.MeshCaster`, a trimesh, or a function returning
        either or None, run in a background thread once the tracks first thin out (`lift_warn`): reading the
        mesh and importing Open3D take about a second once, which a well-covered video never pays and a
        frame that needs lifting should not wait for), for lifting; None tracks against the map's points only.
    Call `process(rgb)` once per frame in order; `reset()` forgets the motion state (e.g. at a cut).
    `seconds` accumulates the time of each step (klt, pnp, sift, lift).
    """

    def __init__(self, tmap: TrackingMap, camera: Camera, cfg: TrackerConfig | None = None, mesh=None):
        if camera.size is None:
            raise ValueError("the tracker's camera needs the frame size (Camera.with_size / scaled_to)")
        self.map = tmap
        self.cfg = cfg or TrackerConfig()
        self.camera = camera
        self.width, self.height = camera.size
        self._matcher: MapMatcher | None = None
        map_matcher(tmap, wait=False)  # the first frame relocalises against it: built while the caller sets up
        self._csr = None
        self._mesh = mesh if self.cfg.lift else None
        self.lifting = self._mesh is not None
        # map points, then the points lifted along the video (rows of one table, so tracks index one array)
        self._X = np.asarray(tmap.points_xyz, np.float64)
        self._n_map = tmap.n_points
        self._sigma_map, self._sigma_lifted = self._point_sigmas()
        self.seconds = dict.fromkeys(("klt", "pnp", "sift", "lift"), 0.0)
        self.counts = dict.fromkeys(("refresh", "relocalise"), 0)  # SIFT detections of each kind
        side = max(self.width, self.height)
        self._klt_s = max(0.5, self.cfg.klt_max_side / side) if 0 < self.cfg.klt_max_side < side else 1.0
        self._klt_levels = max(1, round(self.cfg.klt_levels + np.log2(self._klt_s)))  # same coarsest scale
        self._klt_refine = self.cfg.klt_refine and self._klt_s < 1.0
        # refined at full size, the downscaled pass only has to land in the right basin: a window of the
        # same reach in the scene suffices there
        self._klt_win = (2 * round(self.cfg.klt_win * self._klt_s / 2) + 1) if self._klt_refine else self.cfg.klt_win
        self.n_lifted = 0  # lifted candidates
        self.n_promoted = 0  # ... confirmed and used for PnP
        self._n_frames = 0  # frames given so far (`process`, `anchor`): the index of the next one
        self._ahead: deque = deque()  # (frame index, Future of (gray, xy, desc)): refresh SIFT started early
        self._ahead_pool = None
        self.reset()

    def _point_sigmas(self) -> tuple[np.ndarray | None, float]:
        """Expected image error (px of this video) of each map point, (P,), and of a lifted point: the 2D
        noise floor `point_sigma_px` and the point's own disagreement among its photos (`map.point_errors`,
        scaled from photo to video pixels) added in quadrature; (None, nan) when `point_sigma_px` is 0."""
        s0 = self.cfg.point_sigma_px
        if s0 <= 0 or self._n_map == 0:
            return None, float("nan")
        scale = self.camera.fx / float(self.map.camera_K[0, 0])
        sig = np.sqrt(s0**2 + (scale * point_errors(self.map)) ** 2)
        return sig, float(median(sig))

    @property
    def matcher(self) -> MapMatcher:
        if self._matcher is None:
            self._matcher = map_matcher(self.map)
        return self._matcher

    def reset(self) -> None:
        """Forget tracks and motion (the next frame is relocalised)."""
        self._prev_gray = None
        self._prev_full = None  # the previous frame at full size, for the refinement (`klt_refine`)
        self._tr_xy = np.zeros((0, 2), np.float32)
        self._tr_pid = np.zeros(0, np.int64)
        self._clear_candidates()
        self._last = None
        self._vel = np.eye(4)
        self._since_refresh = 0
        self._since_lift = 0
        self._coasted = 0
        self._smoother = PoseSmoother() if self.cfg.smooth else None

    def _warm(self) -> None:
        """Start building the ray caster in a background thread (once; a no-op when it is given built)."""
        if callable(self._mesh) and not isinstance(self._mesh, MeshCaster):
            from concurrent.futures import ThreadPoolExecutor

            pool = ThreadPoolExecutor(1, thread_name_prefix="lift-mesh", initializer=name_native)
            self._mesh = pool.submit(self._mesh)
            pool.shutdown(wait=False)

    @property
    def caster(self) -> MeshCaster | None:
        """The mesh's ray caster (the first call waits for the background build if still running), None
        without lifting."""
        self._warm()
        if self._mesh is not None and not isinstance(self._mesh, MeshCaster):
            t0 = time.perf_counter()
            m = self._mesh.result() if hasattr(self._mesh, "result") else self._mesh  # waits only if still building
            self._mesh = m if m is None or isinstance(m, MeshCaster) else MeshCaster.from_trimesh(m)
            self.lifting = self._mesh is not None
            self.seconds["lift"] += time.perf_counter() - t0
        return self._mesh

    def _clear_candidates(self) -> None:
        self._cd_xy = np.zeros((0, 2), np.float32)  # lifted points not yet confirmed: OpenCV pixels
        self._cd_pid = np.zeros(0, np.int64)  # ... their rows of the point table
        self._cd_ok = np.zeros(0, np.int64)  # ... consecutive frames they reprojected well

    # ---- public --------------------------------------------------------------------------------
    def ahead(self, rgb: np.ndarray, k: int) -> None:
        """A frame that comes after `k` (>= 1) more frames, rgb (H, W, 3) uint8 (or gray (H, W)): when its
        refresh will be due by the count of frames alone (`refresh_every` after the last SIFT detection, the
        tracks staying healthy until then), its SIFT is detected now, in a thread of its own.

        The refresh SIFT is most of a refresh frame's work; OpenCV releases the GIL, so detected ahead it
        overlaps the tracking of the frames before. The poses do not depend on it: a refresh takes the result
        only for its own frame (equal pixels) and detects as usual otherwise (a refresh triggered by weak
        tracks, or a guess that did not come true: then that detection is wasted CPU time)."""
        every = self.cfg.refresh_every
        if not every or k < 1:
            return
        # the counter after the next frame: 1 more while tracking, 0 after a relocalisation
        since = self._since_refresh if self._last is not None else -1
        if since + k + 1 != every:
            return
        if self._ahead_pool is None:
            from concurrent.futures import ThreadPoolExecutor

            self._ahead_pool = ThreadPoolExecutor(1, thread_name_prefix="sift-refresh", initializer=name_native)
        side = self.cfg.refresh_max_side

        def detect():
            gray = to_gray(rgb)  # OpenCV's detection keeps no state between calls: safe beside the tracker's
            return (gray, *detect_sift_gray(gray, 800, side))

        while self._ahead and self._ahead[0][0] < self._n_frames:  # guesses for frames gone by (no refresh)
            self._ahead.popleft()[1].cancel()
        self._ahead.append((self._n_frames + k, self._ahead_pool.submit(detect)))

    def process(self, rgb: np.ndarray) -> FramePose:
        """Pose of the next frame: rgb (H, W, 3) uint8 (or gray (H, W))."""
        self._n_frames += 1
        gray = to_gray(rgb)
        if gray.shape != (self.height, self.width):
            raise ValueError(f"frame is {gray.shape[1]}x{gray.shape[0]}, tracker expects {self.width}x{self.height}")
        klt_gray = self._klt_image(gray)
        pred = None if self._last is None else self._vel @ self._last
        status, sol = "tracked", None
        if pred is not None and len(self._tr_pid) >= self.cfg.min_inliers_track:
            sol = self._track(klt_gray, pred, gray)
            if sol is not None and self._refresh_due(int(sol.inliers.sum())):
                sol = self._refresh(gray, sol) or sol
        if sol is None:
            status = "relocalised"
            self._clear_candidates()  # their tracks were of the previous frame
            sol = self._relocalise(gray, pred)
        self._prev_gray, self._prev_full = klt_gray, gray
        if sol is None:
            return self._no_measurement(pred)
        cfw = sol.cam_from_world
        self._coasted = 0
        self._vel = cfw @ invert(self._last) if (self._last is not None and status == "tracked") else np.eye(4)
        self._last = cfw
        # inliers: PnP's, or more when it solved on map points alone and the lifted tracks it explains count
        n = max(int(sol.inliers.sum()), len(self._tr_pid))
        if self.lifting:
            self._check_candidates(cfw)
            self._lift_new(gray, cfw)
        ratio = min(1.0, n / max(len(sol.inliers), 1))
        thr = self.cfg.reproj_px
        conf = float(np.clip(ratio * min(1.0, n / 100.0) * (1.0 - sol.rms / (2 * thr)), 0.0, 1.0))
        out = cfw if self._smoother is None else self._smoother(cfw, sol.depth)
        spread = spread_fraction(self._tr_xy, self.width, self.height)
        state = frame_state(True, True, n, spread, self.cfg.states)
        return FramePose(out, status, conf, n, float(sol.rms), state, spread, int((self._tr_pid >= self._n_map).sum()))

    def anchor(self, rgb: np.ndarray, cam_from_world: np.ndarray, xy: np.ndarray, pid: np.ndarray) -> FramePose:
        """Take a frame whose pose is known (a keyframe of the reconstruction): its observations `xy` (M, 2),
        OpenCV pixels of this frame, of map points `pid` (M,) become the tracks and `cam_from_world` (4, 4)
        the pose, reported as it is; the next frames are tracked on from here (no relocalisation)."""
        self._n_frames += 1
        gray = to_gray(rgb)
        vel = self._vel if self._last is not None else np.eye(4)
        self.reset()
        self._prev_gray, self._prev_full = self._klt_image(gray), gray
        cfw = np.asarray(cam_from_world, np.float64)
        xy = np.asarray(xy, np.float32).reshape(-1, 2)
        inside = self._inside(xy)
        self._keep_tracks(xy[inside], np.asarray(pid, np.int64)[inside])
        self._last, self._vel = cfw, vel
        if self.lifting:
            self._lift_new(gray, cfw)
        n = len(self._tr_pid)
        uv, _ = self._project(cfw, self._X[self._tr_pid])
        rms = float(np.sqrt(np.mean(np.sum((uv - self._tr_xy) ** 2, axis=1)))) if n else float("nan")
        spread = spread_fraction(self._tr_xy, self.width, self.height)
        return FramePose(cfw, "keyframe", 1.0, n, rms, frame_state(True, True, n, spread, self.cfg.states), spread)

    def _no_measurement(self, pred: np.ndarray | None) -> FramePose:
        """No pose measured: the prediction as a LIMITED pose while coasting is allowed, else lost."""
        self._tr_xy, self._tr_pid = np.zeros((0, 2), np.float32), np.zeros(0, np.int64)
        self._clear_candidates()
        if pred is not None and self._coasted < self.cfg.coast_frames:
            self._coasted += 1
            self._last = pred  # keep the velocity: the next frames are predicted from here
            out = pred if self._smoother is None else self._smoother(pred, self._median_depth(pred))
            return FramePose(out, "predicted", 0.0, 0, float("nan"), frame_state(True, False, 0, 0.0))
        self._last, self._vel, self._coasted = None, np.eye(4), 0
        if self._smoother is not None:
            self._smoother.reset()
        return LOST

    def _median_depth(self, cam_from_world: np.ndarray) -> float:
        z = self.map.points_xyz[:: max(1, self.map.n_points // 500)] @ cam_from_world[2, :3] + cam_from_world[2, 3]
        z = z[z > 0]
        return float(median(z)) if len(z) else 1.0

    # ---- steps ---------------------------------------------------------------------------------
    def _klt_image(self, gray: np.ndarray) -> np.ndarray:
        """The frame as KLT sees it: downscaled by `klt_max_side`, or as it is."""
        import cv2

        if self._klt_s == 1.0:
            return gray
        size = (round(self.width * self._klt_s), round(self.height * self._klt_s))
        return cv2.resize(gray, size, interpolation=cv2.INTER_AREA)

    def _track(self, gray: np.ndarray, pred: np.ndarray, full: np.ndarray) -> PnPSolution | None:
        """KLT from the previous frame (seeded by the predicted pose), then PnP; None when it fails checks.

        gray : the frame at KLT's scale (`_klt_image`), full : at full size (H, W) uint8, for the refinement;
        tracks are kept in full-frame OpenCV pixels."""
        import cv2

        cfg = self.cfg
        t0 = time.perf_counter()
        n_tr = len(self._tr_pid)
        xy0 = np.concatenate([self._tr_xy, self._cd_xy])  # tracks and candidates in one KLT call
        pid0 = np.concatenate([self._tr_pid, self._cd_pid])
        s = np.float32(self._klt_s)
        # OpenCV pixel centres sit at integers: scaling is about the corner at (-0.5, -0.5)
        p0 = ((xy0 + 0.5) * s - 0.5).astype(np.float32).reshape(-1, 1, 2)
        guess = self._project(pred, self._X[pid0])[0].astype(np.float32).reshape(-1, 1, 2)
        guess = (guess + 0.5) * s - 0.5
        lk = dict(
            winSize=(self._klt_win, self._klt_win),
            maxLevel=self._klt_levels,
            criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, cfg.klt_iters, cfg.klt_eps),
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
        )
        p1, st, _ = cv2.calcOpticalFlowPyrLK(self._prev_gray, gray, p0, guess.copy(), **lk)
        prev, cur = self._prev_gray, gray
        if self._klt_refine:  # the full-size fixed point from the downscaled answer
            p0 = np.ascontiguousarray(xy0, np.float32).reshape(-1, 1, 2)
            p1 = (p1 + 0.5) / s - 0.5
            lk.update(winSize=(cfg.klt_win, cfg.klt_win), maxLevel=0)
            p1r, st3, _ = cv2.calcOpticalFlowPyrLK(self._prev_full, full, p0, p1.copy(), **lk)
            # a refinement that wanders off from where the downscaled pass landed found another basin
            near = np.linalg.norm((p1r - p1).reshape(-1, 2), axis=1) < cfg.fb_px
            st = ((st.ravel() == 1) & (st3.ravel() == 1) & near).astype(np.uint8)
            p1, prev, cur, s = p1r, self._prev_full, full, np.float32(1.0)
        # the backward check (at full size when refined) starts at the known answer: few levels needed
        lk["maxLevel"] = cfg.klt_back_levels
        p0b, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, p0.copy(), **lk)
        p1 = (p1.reshape(-1, 2) + 0.5) / s - 0.5
        p0b = (p0b.reshape(-1, 2) + 0.5) / s - 0.5
        ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm(p0b - xy0, axis=1) < cfg.fb_px)
        ok &= self._inside(p1)
        okc = ok[n_tr:]
        self._cd_xy, self._cd_pid, self._cd_ok = p1[n_tr:][okc], self._cd_pid[okc], self._cd_ok[okc]
        ok = ok[:n_tr]
        xy, pid = p1[:n_tr][ok], self._tr_pid[ok]
        self._since_refresh += 1
        self.seconds["klt"] += time.perf_counter() - t0
        if len(pid) < cfg.min_inliers_track:
            return None
        sol, keep = self._solve_tracks(xy, pid, cfg.reproj_px)
        if sol is None or not self._accept(sol, cfg.min_inliers_track, 0.5, pred, 1.0):
            return None
        self._keep_tracks(xy[keep], pid[keep])
        return sol

    def _refresh_due(self, n_inliers: int) -> bool:
        """Re-anchor now? When the tracked inliers are few, or `refresh_every` frames after the last
        SIFT detection (`refresh_every_healthy` while the tracks are many and spread)."""
        cfg = self.cfg
        if n_inliers < cfg.min_tracks:
            return True
        if not cfg.refresh_every:
            return False
        every = cfg.refresh_every
        if cfg.refresh_every_healthy > every and n_inliers >= cfg.healthy_tracks * cfg.max_tracks:
            if spread_fraction(self._tr_xy, self.width, self.height) >= cfg.healthy_spread:
                every = cfg.refresh_every_healthy
        return self._since_refresh >= every

    def _refresh(self, gray: np.ndarray, sol: PnPSolution) -> PnPSolution | None:
        """Match SIFT to the map, keep matches the current pose explains, re-solve with the tracks."""
        cfg = self.cfg
        self._since_refresh = 0
        self.counts["refresh"] += 1
        xy, pid = self._guided_matches(gray, sol.cam_from_world)
        if len(pid) == 0:
            return None
        xy = xy.astype(np.float32)
        if cfg.refresh_replace:  # the fresh SIFT positions first: `_keep_tracks` favours them in full cells
            old = ~np.isin(self._tr_pid, pid)
            xy, pid = np.concatenate([xy, self._tr_xy[old]]), np.concatenate([pid, self._tr_pid[old]])
        else:
            new = ~np.isin(pid, self._tr_pid)
            xy, pid = np.concatenate([self._tr_xy, xy[new]]), np.concatenate([self._tr_pid, pid[new]])
        sol2, keep = self._solve_tracks(xy, pid, cfg.reproj_px)
        if sol2 is None or not self._accept(sol2, cfg.min_inliers_track, 0.5, sol.cam_from_world, 0.5):
            return None
        self._keep_tracks(xy[keep], pid[keep])
        return sol2

    def _solve_tracks(self, xy: np.ndarray, pid: np.ndarray, thr: float) -> tuple[PnPSolution | None, np.ndarray]:
        """PnP of tracks xy (N, 2) of point rows pid (N,): on the map's own points while at least
        `lift_use_below` are tracked (lifted points then only follow), else on all. Returns the solution and
        the tracks to keep (N,) bool: its inliers, and the lifted points it did not use that it explains."""
        use = pid < self._n_map
        if use.sum() >= self.cfg.lift_use_below or use.all():
            sol = self._solve(pid[use], xy[use], thr)
            if sol is None or use.all():
                return sol, (np.zeros(len(pid), bool) if sol is None else sol.inliers)
            keep = np.zeros(len(pid), bool)
            keep[np.flatnonzero(use)[sol.inliers]] = True
            uv, z = self._project(sol.cam_from_world, self._X[pid[~use]])
            keep[~use] = (z > 0) & (np.linalg.norm(uv - xy[~use], axis=1) < thr)
            return sol, keep
        sol = self._solve(pid, xy, thr)
        return sol, (np.zeros(len(pid), bool) if sol is None else sol.inliers)

    def _relocalise(self, gray: np.ndarray, prior: np.ndarray | None) -> PnPSolution | None:
        """Pose from SIFT matches against the whole map; None when the checks fail."""
        cfg = self.cfg
        self._since_refresh = 0
        self.counts["relocalise"] += 1
        xy, pid = self._sift_matches(gray)
        if len(pid) < cfg.min_inliers_reloc:
            return None
        sol = self._solve(pid, xy, 1.5 * cfg.reproj_px)
        if sol is None or not self._accept(sol, cfg.min_inliers_reloc, cfg.min_inlier_ratio_reloc, None, 0.0):
            return None
        strong = int(sol.inliers.sum()) >= cfg.strong_reloc_inliers
        if prior is not None and not strong and not self._accept(sol, 0, 0.0, prior, 2.0):
            return None
        if not self._spread_ok(xy[sol.inliers]):
            return None
        self._keep_tracks(xy[sol.inliers].astype(np.float32), pid[sol.inliers])
        return sol

    # ---- helpers -------------------------------------------------------------------------------
    def _sift_matches(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Frame SIFT matched to the map: xy (M, 2) OpenCV pixels, map point rows (M,)."""
        t0 = time.perf_counter()
        out = match_to_map(gray, self.matcher, self.cfg.sift_features, self.cfg.sift_max_side, self.cfg.ratio)
        self.seconds["sift"] += time.perf_counter() - t0
        return out

    def _guided_matches(self, gray: np.ndarray, cam_from_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Frame SIFT matched to the map points projecting near them (radius `guided_radius_px`) by the pose.

        Descriptor distance of a point = its nearest observation's; a keypoint takes its best point when the
        distance is below `max_desc_dist` and clearly better than the second point in the radius (ratio test).
        """
        t0 = time.perf_counter()
        try:
            return self._guided(gray, cam_from_world)
        finally:
            self.seconds["sift"] += time.perf_counter() - t0

    def _refresh_sift(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`detect_sift(gray, 800, refresh_max_side)` of this frame: the result detected ahead (`ahead`) when
        there is one for it, else detected now."""
        now = self._n_frames - 1  # this frame's index
        while self._ahead and self._ahead[0][0] <= now:
            at, fut = self._ahead.popleft()
            if at != now:
                fut.cancel()  # a guess that did not come true: not waited for (not run, if not started)
                continue
            try:
                g, xy, desc = fut.result()
            except Exception:  # detected here, as without it
                break
            if g.shape == gray.shape and np.array_equal(g, gray):
                return xy, desc
        return detect_sift(gray, 800, self.cfg.refresh_max_side)

    def _guided(self, gray: np.ndarray, cam_from_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.cfg
        xy, desc = self._refresh_sift(gray)
        if len(xy) == 0:
            return np.zeros((0, 2)), np.zeros(0, np.int64)
        xy = opencv_from_colmap_px(xy)
        uv, z = self._project(cam_from_world, self.map.points_xyz)
        vis = np.flatnonzero((z > 0) & self._inside(uv))
        if len(vis) == 0:
            return np.zeros((0, 2)), np.zeros(0, np.int64)
        kp, near = pairs_within(xy, uv[vis], cfg.guided_radius_px)
        if len(kp) == 0:
            return np.zeros((0, 2)), np.zeros(0, np.int64)
        pts = vis[near]
        order, start = self._obs_by_point()
        cnt = start[pts + 1] - start[pts]
        pair = np.repeat(np.arange(len(kp)), cnt)  # one row per (keypoint, observation of a candidate point)
        first = np.repeat(start[pts], cnt)
        offs = np.arange(len(pair)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        obs = order[first + offs]
        d = np.linalg.norm(desc[kp[pair]].astype(np.float32) - self.map.obs_desc[obs].astype(np.float32), axis=1)
        dmin = np.full(len(kp), np.inf)
        np.minimum.at(dmin, pair, d)  # distance of each (keypoint, point) pair
        o = np.lexsort((dmin, kp))  # by keypoint, then distance
        kp_s, d_s, p_s = kp[o], dmin[o], pts[o]
        head = np.r_[True, kp_s[1:] != kp_s[:-1]]
        idx = np.flatnonzero(head)
        second = np.full(len(idx), np.inf)
        has2 = np.r_[kp_s[1:] == kp_s[:-1], False][idx]
        second[has2] = d_s[idx[has2] + 1]
        good = (d_s[idx] < cfg.max_desc_dist) & (d_s[idx] < cfg.ratio * second)
        sel = idx[good]
        k_sel, p_sel, d_sel = kp_s[sel], p_s[sel], d_s[sel]
        o2 = np.argsort(d_sel)  # one keypoint per point: the closest descriptor
        _, u = np.unique(p_sel[o2], return_index=True)
        keep = o2[u]
        return xy[k_sel[keep]], p_sel[keep].astype(np.int64)

    def _obs_by_point(self) -> tuple[np.ndarray, np.ndarray]:
        """Observations grouped by point: order (O,) and start (P + 1,), point p owns order[start[p]:start[p+1]]."""
        if self._csr is None:
            order = np.argsort(self.map.obs_point, kind="stable")
            start = np.searchsorted(self.map.obs_point[order], np.arange(self.map.n_points + 1))
            self._csr = (order, start)
        return self._csr

    def _project(self, cam_from_world: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV pixels (N, 2) and depths (N,) of world points, with the frame's distortion."""
        return project(self.camera, cam_from_world, X)

    def _solve(self, pid: np.ndarray, xy: np.ndarray, thr: float) -> PnPSolution | None:
        """PnP of point rows pid (N,) seen at xy (N, 2), weighted by the points' expected errors when
        `point_sigma_px` > 0."""
        t0 = time.perf_counter()
        sigma = None
        if self._sigma_map is not None:
            sigma = np.full(len(pid), self._sigma_lifted)
            mp = pid < self._n_map
            sigma[mp] = self._sigma_map[pid[mp]]
        sol = solve_pnp(self.camera, self._X[pid], xy, thr, self.cfg.ransac_iters, self.cfg.robust_px, sigma)
        self.seconds["pnp"] += time.perf_counter() - t0
        return sol

    # ---- lifting -------------------------------------------------------------------------------
    def _check_candidates(self, cam_from_world: np.ndarray) -> None:
        """Candidates that reproject within `lift_px` by this frame's pose count one more frame, the others
        go; those with `lift_confirm` frames become tracks (used by PnP from the next frame on)."""
        if len(self._cd_pid) == 0:
            return
        cfg = self.cfg
        uv, z = self._project(cam_from_world, self._X[self._cd_pid])
        tol = cfg.lift_px * max(1.0, max(self.width, self.height) / 640.0)
        good = (z > 0) & (np.linalg.norm(uv - self._cd_xy, axis=1) < tol)
        self._cd_xy, self._cd_pid, self._cd_ok = self._cd_xy[good], self._cd_pid[good], self._cd_ok[good] + 1
        done = self._cd_ok >= cfg.lift_confirm
        if done.any():
            self.n_promoted += int(done.sum())
            self._tr_xy = np.concatenate([self._tr_xy, self._cd_xy[done]])
            self._tr_pid = np.concatenate([self._tr_pid, self._cd_pid[done]])
            self._cd_xy, self._cd_pid, self._cd_ok = self._cd_xy[~done], self._cd_pid[~done], self._cd_ok[~done]

    def _lift_new(self, gray: np.ndarray, cam_from_world: np.ndarray) -> None:
        """Where tracks are missing, detect corners away from the tracks and lift them onto the mesh."""
        import cv2

        cfg = self.cfg
        self._since_lift += 1
        have = len(self._tr_pid) + len(self._cd_pid)
        spread = spread_fraction(np.concatenate([self._tr_xy, self._cd_xy]), self.width, self.height)
        if have < cfg.lift_warn * cfg.max_tracks or spread < cfg.lift_warn * cfg.lift_spread / cfg.lift_below:
            self._warm()  # tracks are thinning: have the mesh ready before it is needed
        if self._since_lift < cfg.lift_every or have >= cfg.max_tracks:
            return
        if have >= cfg.lift_below * cfg.max_tracks and spread >= cfg.lift_spread:
            return
        t0 = time.perf_counter()
        self._since_lift = 0
        # Corners are found on a downscaled frame: the lifted point is that of the pixel KLT then follows,
        # so a corner need not be located precisely, and full-size detection costs ~4x at 720p.
        s = min(1.0, cfg.lift_detect_side / max(self.width, self.height))
        small = (
            gray
            if s == 1.0
            else cv2.resize(gray, (round(self.width * s), round(self.height * s)), interpolation=cv2.INTER_AREA)
        )
        mask = np.full(small.shape, 255, np.uint8)
        r = max(1, int(round(cfg.lift_min_dist_px * s)))
        for x, y in ((np.concatenate([self._tr_xy, self._cd_xy]) + 0.5) * s - 0.5).astype(int):
            cv2.circle(mask, (int(x), int(y)), r, 0, -1)
        want = min(cfg.lift_new, cfg.max_tracks - have)
        pts = cv2.goodFeaturesToTrack(
            small,
            maxCorners=want,
            qualityLevel=0.01,
            minDistance=max(1.0, cfg.lift_min_dist_px * s),
            mask=mask,
            blockSize=5,
        )
        if pts is not None:
            xy = (pts.reshape(-1, 2).astype(np.float64) + 0.5) / s - 0.5  # OpenCV pixels of the full frame
            xy = xy[self._inside(xy)]
            caster = self.caster
            if caster is None:
                return
            X, valid = lift_points(caster, self.camera, cam_from_world, xy, cfg.lifting)
            xy, X = xy[valid], X[valid]
            rows = np.arange(len(self._X), len(self._X) + len(X))
            self._X = np.concatenate([self._X, X])
            self._cd_xy = np.concatenate([self._cd_xy, xy.astype(np.float32)])
            self._cd_pid = np.concatenate([self._cd_pid, rows])
            self._cd_ok = np.concatenate([self._cd_ok, np.zeros(len(rows), np.int64)])
            self.n_lifted += len(rows)
        self.seconds["lift"] += time.perf_counter() - t0

    def _accept(
        self, sol: PnPSolution, min_inliers: int, min_ratio: float, prior: np.ndarray | None, jump_scale: float
    ) -> bool:
        """Quality checks: inlier count and ratio, RMS error, and jump from the prior pose."""
        n = int(sol.inliers.sum())
        if n < min_inliers or n < min_ratio * len(sol.inliers) or sol.rms > self.cfg.max_rms_px:
            return False
        if prior is not None:
            rot = rotation_error_deg(sol.cam_from_world[:3, :3], prior[:3, :3])
            move = np.linalg.norm(camera_center(sol.cam_from_world) - camera_center(prior))
            if rot > jump_scale * self.cfg.max_jump_deg or move > jump_scale * self.cfg.max_jump_frac * sol.depth:
                log.debug("pose rejected: jump of %.1f deg, %.3f (depth %.3f)", rot, move, sol.depth)
                return False
        return True

    def _spread_ok(self, xy: np.ndarray) -> bool:
        """Inliers must cover a fair part of the frame (a cluster of chance matches does not)."""
        if len(xy) < 2:
            lo, hi = np.percentile(xy, 10, axis=0), np.percentile(xy, 90, axis=0)
        else:  # numpy's values, without its percentile's np.unique (whose first call imports numpy.ma)
            lo, hi = percentiles_10_90(np.asarray(xy))
        return bool((hi - lo).prod() > 0.02 * self.width * self.height)

    def _inside(self, xy: np.ndarray) -> np.ndarray:
        m = 2.0
        return (xy[:, 0] >= m) & (xy[:, 1] >= m) & (xy[:, 0] < self.width - 1 - m) & (xy[:, 1] < self.height - 1 - m)

    def _keep_tracks(self, xy: np.ndarray, pid: np.ndarray) -> None:
        """Keep at most max_tracks tracks, spread over a grid of cells (the first ones of a full cell)."""
        n = self.cfg.max_tracks
        xy = np.asarray(xy, np.float32)
        if len(pid) > n:
            cells = 8
            cx = np.clip((xy[:, 0] * cells / self.width).astype(int), 0, cells - 1)
            cy = np.clip((xy[:, 1] * cells / self.height).astype(int), 0, cells - 1)
            cell = cy * cells + cx
            order = np.lexsort((np.arange(len(pid)), cell))
            rank = np.empty(len(pid), int)
            starts = np.searchsorted(cell[order], cell[order], side="left")
            rank[order] = np.arange(len(pid)) - starts  # position within its cell
            keep = np.argsort(rank, kind="stable")[:n]
            xy, pid = xy[keep], pid[keep]
        self._tr_xy, self._tr_pid = xy, np.asarray(pid, np.int64)
