"""The composite's pose sources (`render.threads.PoseSource`): a poses file, the model tracker against a
workspace (for the workspace's own video, anchored at its keyframes), or the model tracker against a mesh
alone. Which one a run uses is decided once, in
`composite.inputs`."""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import InputError
from ..geometry import invert
from ..poses_io import read_tum
from ..track.keyframed import is_source_video, keyframed_tracking
from ..track.map import load_tracking_map
from ..track.mesh_map import build_mesh_map
from ..track.mesh_track import mesh_caster, mesh_tracker_config, video_intrinsics
from ..track.run import fit_focal, frame_camera, make_tracker
from ..track.states import summarise
from ..track.tracker import TrackerConfig
from ..video_io import FrameSource
from ..workspace import Workspace

log = logging.getLogger(__name__)

FOCAL_MISMATCH_PX = 2.0
"""Median reprojection error (px) of the tracked frames above which the video's focal length is suspect
(a reconstruction's own frames track well under 1 px)."""
FOCAL_MISMATCH = 0.02
"""Relative difference between the photos' focal length (scaled) and one fitted on the video above which
composite warns: PnP absorbs a wrong focal into the camera distance, so the reprojection error alone
hardly shows it, while the drawn objects come out at another size."""
FOCAL_CHECK_FRAMES = 3
"""Frames of the focal check run when no intrinsics are given (a few seconds)."""


class FilePoses:
    """cam_from_world per frame from a TUM file (world_from_cam per line, nan = no pose)."""

    def __init__(self, path: Path, n_frames: int):
        _, wfc = read_tum(path)
        if len(wfc) < n_frames:
            raise InputError(f"{path} has {len(wfc)} poses but the video has {n_frames} frames")
        if len(wfc) > n_frames:
            log.warning("%s has %d poses for %d frames; using the first %d", path, len(wfc), n_frames, n_frames)
        self.path, self.world_from_cam = Path(path), wfc

    def cam_from_world(self, i: int, rgb: np.ndarray) -> np.ndarray | None:
        if i >= len(self.world_from_cam):
            return None
        T = self.world_from_cam[i]
        return invert(T) if np.all(np.isfinite(T)) else None

    def describe_failure(self, n: int) -> str:
        return f"0/{n} frames have a pose in {self.path}: nothing to composite"

    def summary(self, n: int, with_pose: int) -> tuple[str, str]:
        return "frames with a pose (--poses-in)", f"{with_pose}/{n}"

    def stats(self) -> dict:
        return {}

    def warnings(self) -> list[str]:
        return []


class TrackedPoses:
    """cam_from_world per frame from the model tracker (occlusar.track) against the workspace."""

    def __init__(self, ws: Workspace, src: FrameSource, given: Camera | None, estimate_focal: bool, tracker_cfg=None):

        tmap = load_tracking_map(ws)
        camera = frame_camera(tmap, src.width, src.height, given)
        self.focal_check = None  # (focal fitted on a few frames, focal used) when the default camera is used
        if estimate_focal and given is None:
            camera = fit_focal(tmap, src, camera)
        elif given is None:
            with _quiet("occlusar.track"):  # a check, not a fit the user asked for: its messages would mislead
                self.focal_check = (fit_focal(tmap, src, camera, FOCAL_CHECK_FRAMES).fx, camera.fx)
        self.estimated_focal = estimate_focal and given is None
        self.given = given is not None
        self.photos_size = tuple(int(v) for v in tmap.camera_size)
        self.video_size = (src.width, src.height)
        self.camera = camera
        self.tracker = make_tracker(ws, tmap, camera, tracker_cfg or TrackerConfig())
        self.path = src.path
        self.reproj: list[float] = []
        self.frames: list = []  # track.tracker.FramePose per frame (state, inliers, RMS), for --states

    def cam_from_world(self, i: int, rgb: np.ndarray) -> np.ndarray | None:
        fp = self.tracker.process(rgb)
        self.frames.append(fp)
        if fp.cam_from_world is None:
            return None
        if fp.n_inliers:
            self.reproj.append(fp.reproj_err)
        return np.asarray(fp.cam_from_world, dtype=np.float64)

    def ahead(self, rgb: np.ndarray, k: int) -> None:
        """A frame whose pose is asked for after `k` more frames (`Tracker.ahead`: its refresh SIFT early)."""
        self.tracker.ahead(rgb, k)

    def describe_failure(self, n: int) -> str:
        return (
            f"0/{n} frames tracked: no frame of {self.path} could be localised in the reconstruction; "
            "is it a video of the reconstructed scene?" + self._focal_hint()
        )

    def summary(self, n: int, with_pose: int) -> tuple[str, str]:
        return "frames tracked", f"{with_pose}/{n}"

    def _focal_hint(self) -> str:
        return "" if self.given or self.estimated_focal else " (another camera or zoom: try --estimate-focal)"

    def stats(self) -> dict:

        med = float(np.median(self.reproj)) if self.reproj else float("nan")
        t = self.tracker
        return {
            "median_reproj_px": round(med, 3),
            "focal_px": round(self.camera.fx, 2),
            "estimated_focal": self.estimated_focal,
            "focal_check_px": None if self.focal_check is None else round(self.focal_check[0], 2),
            "states": summarise([fp.state for fp in self.frames]),
            "lifting": t.lifting,
            "lifted_points": t.n_lifted,
            "lifted_points_used": t.n_promoted,
            "tracker_seconds": {k: round(v, 3) for k, v in t.seconds.items()},
        }

    def warnings(self) -> list[str]:
        """Signs that the default intrinsics do not fit the video, with what to do about it."""
        if self.given or self.estimated_focal:
            return []
        out = []
        (w0, h0), (w, h) = self.photos_size, self.video_size
        if (w0, h0) != (w, h):
            out.append(
                f"the video is {w}x{h}, the photos {w0}x{h0}: its intrinsics are the photos' camera "
                "scaled, which holds only for the same camera and zoom; pass --intrinsics, or "
                "--estimate-focal to fit the focal length"
            )
        if self.focal_check is not None:
            fitted, used = self.focal_check
            if abs(fitted / used - 1.0) > FOCAL_MISMATCH:
                out.append(
                    f"the video's focal length looks like {fitted:.1f} px, not the photos' {used:.1f} px "
                    f"({100 * (fitted / used - 1):+.1f} %): another camera or zoom? rerun with "
                    "--estimate-focal, or give --intrinsics"
                )
        med = float(np.median(self.reproj)) if self.reproj else float("nan")
        if med > FOCAL_MISMATCH_PX:
            out.append(
                f"median reprojection error of the tracked frames is {med:.1f} px (over "
                f"{FOCAL_MISMATCH_PX:g} px suggests another focal length than the photos'); "
                "try --estimate-focal or --intrinsics"
            )
        return out


class MeshTrackedPoses(TrackedPoses):
    """cam_from_world per frame from the model tracker against a mesh alone (`track.mesh_map`): no
    reconstruction, the map rendered from the mesh and kept in the workspace folder `ws` (the map folder).
    Intrinsics: `given`, else the frames' EXIF, else a focal fit against the map (`track.mesh_track`)."""

    def __init__(
        self, ws: Workspace, mesh: Path, src: FrameSource, given: Camera | None, estimate_focal: bool, tracker_cfg=None
    ):

        mm = build_mesh_map(mesh, ws)
        self.intrinsics = video_intrinsics(mm.tmap, src, given, estimate_focal)
        self.focal_check = None
        self.estimated_focal = self.intrinsics.source.startswith("estimated")
        self.given = True  # no photos' camera to compare the video with
        self.photos_size = self.video_size = (src.width, src.height)
        self.camera = self.intrinsics.camera
        tcfg = mesh_tracker_config(tracker_cfg or TrackerConfig(), src.width, src.height, int(max(mm.tmap.camera_size)))
        lazy = (lambda: mesh_caster(mesh)) if tcfg.lift else None  # read when lifting is first needed
        self.tracker = make_tracker(None, mm.tmap, self.camera, tcfg, lazy)
        self.path = src.path
        self.reproj: list[float] = []
        self.frames: list = []

    def describe_failure(self, n: int) -> str:
        return (
            f"0/{n} frames tracked: no frame of {self.path} could be localised against the mesh; is it a "
            "video of what the mesh shows?"
            + ("" if self.intrinsics.source == "--intrinsics" else " (check the intrinsics: pass --intrinsics)")
        )

    def stats(self) -> dict:
        return {**super().stats(), "intrinsics_from": self.intrinsics.source}


class KeyframedPoses(TrackedPoses):
    """cam_from_world per frame of the video the workspace was reconstructed from (`track.keyframed`): the
    keyframes' poses from the reconstruction, the frames between tracked from them, with the reconstruction's
    camera scaled to the frames (the same camera: no focal fit, no focal check)."""

    def __init__(self, src: FrameSource, tracker, keyed):
        self.focal_check = None
        self.estimated_focal = False
        self.given = True  # the reconstruction's own camera: no other camera to compare the video with
        self.photos_size = self.video_size = (src.width, src.height)
        self.camera = tracker.camera
        self.tracker, self.keyed = tracker, keyed
        self.path = src.path
        self.reproj: list[float] = []
        self.frames: list = []

    @classmethod
    def of_own_video(cls, ws: Workspace, src: FrameSource, tracker_cfg=None) -> KeyframedPoses | None:
        """The pose source of `src` when it is the workspace's own video with registered keyframes, else None."""

        if not is_source_video(ws, src.path):
            return None
        tmap = load_tracking_map(ws)
        tracker = make_tracker(ws, tmap, frame_camera(tmap, src.width, src.height), tracker_cfg or TrackerConfig())
        keyed = keyframed_tracking(ws, tmap, tracker, src)
        return None if keyed is None else cls(src, tracker, keyed)

    def cam_from_world(self, i: int, rgb: np.ndarray) -> np.ndarray | None:
        fp = self.keyed.process(i, rgb)
        self.frames.append(fp)
        if fp.cam_from_world is None:
            return None
        if fp.n_inliers:
            self.reproj.append(fp.reproj_err)
        return np.asarray(fp.cam_from_world, dtype=np.float64)

    def summary(self, n: int, with_pose: int) -> tuple[str, str]:
        keyed = sum(fp.status == "keyframe" for fp in self.frames)
        return "frames posed", f"{with_pose}/{n} ({keyed} keyframes from the reconstruction, the rest tracked)"

    def stats(self) -> dict:
        return {
            **super().stats(),
            "keyframes_posed": sum(fp.status == "keyframe" for fp in self.frames),
            "intrinsics_from": "the reconstruction's camera (the workspace's own video)",
        }


@contextlib.contextmanager
def _quiet(logger: str):
    """Errors only from `logger` and its children inside the block."""
    lg = logging.getLogger(logger)
    level = lg.level
    lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        lg.setLevel(level)
