"""Tracking a video with a mesh alone: the video's intrinsics without a reconstruction, and the run.

With no photos there is no reconstruction camera to fall back on: the intrinsics come from `--intrinsics`,
else from the frames' EXIF (a folder of photos), else from a focal length fitted on the first frames
against the mesh map (`focal.estimate_focal`, tried from a few initial focal lengths).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import InputError, StageFailed
from ..sfm.colmap_adapter import infer_focal_from_exif
from ..video_io import FrameSource, open_frames, remove_leftovers
from ..view.raycast import MeshCaster
from .focal import calibrate_focal, frame_matches, sweep_focal
from .map import TrackingMap
from .mesh_map import MeshMap, MeshMapConfig, blur_note, build_mesh_map, load_mesh, open_map_dir, triangles
from .run import TrackConfig, TrackingResult, early_frames, run_tracking, write_poses
from .states import summary_line, write_states
from .tracker import TrackerConfig

log = logging.getLogger(__name__)

FOCAL_SEEDS = (0.6, 0.85, 1.2, 1.7)
"""Initial focal lengths of the fit, in units of the frame's longer side (wide angle to short tele)."""


@dataclass(frozen=True)
class VideoIntrinsics:
    """The frames' camera and where it came from ('--intrinsics', 'EXIF', 'estimated')."""

    camera: Camera
    source: str
    detail: str = ""


def exif_camera(source: FrameSource) -> Camera | None:
    """The camera of a folder of photos from the first one's EXIF focal length (principal point at the
    centre, no distortion), or None (a video file, or photos without focal metadata)."""
    if not source.is_folder:
        return None
    f = infer_focal_from_exif(source.path / source.frame_names()[0])
    if f is None or not f > 0:
        return None
    w, h = source.width, source.height
    return Camera.from_params(f, f, w / 2, h / 2, w, h)


def estimate_intrinsics(
    tmap: TrackingMap, source: FrameSource, seed: Camera | None = None, n_frames: int = 6
) -> tuple[Camera, dict]:
    """Focal length fitted on early frames against the map, from `seed`, or from each of FOCAL_SEEDS and the
    focal length of a sweep between them that best explains the frames' matches (MSAC); the fit that
    localises the most frames (then the lowest RMS) wins. StageFailed when none localises."""
    frames = early_frames(source, n_frames)
    w, h = source.width, source.height
    seeds = (
        [seed]
        if seed is not None
        else [Camera.from_params(s * max(w, h), s * max(w, h), w / 2, h / 2, w, h) for s in FOCAL_SEEDS]
    )
    best = None
    matches = frame_matches(tmap, frames)
    if seed is None:
        swept = sweep_focal(matches, (w, h), max(w, h) * np.geomspace(FOCAL_SEEDS[0], FOCAL_SEEDS[-1], 16))
        if swept is not None:
            seeds.append(Camera.from_params(swept, swept, w / 2, h / 2, w, h))
    for cam in seeds:
        fitted, info = calibrate_focal(matches, cam, (w, h), warn=False)
        if info["frames_used"] >= 2 and (
            best is None or (info["frames_used"], -info["rms_px"]) > (best[1]["frames_used"], -best[1]["rms_px"])
        ):
            best = (fitted, info)
    if best is None:
        raise StageFailed(
            f"cannot estimate the focal length of {source.path}: too few of its first frames "
            "localise against the mesh; pass --intrinsics"
        )
    return best


def video_intrinsics(tmap: TrackingMap, source: FrameSource, given: Camera | None, estimate: bool) -> VideoIntrinsics:
    """The frames' camera: `given` (scaled to the frames), else EXIF (refined when `estimate`), else fitted."""
    if given is not None:
        return VideoIntrinsics(given.scaled_to(source.width, source.height, "--intrinsics"), "--intrinsics")
    exif = exif_camera(source)
    if exif is not None and not estimate:
        return VideoIntrinsics(exif, "EXIF", f"f = {exif.fx:.1f} px")
    cam, info = estimate_intrinsics(tmap, source, exif)
    how = f"f = {cam.fx:.1f} px on {info['frames_used']} frames, rms {info['rms_px']:.2f} px"
    log.info("video focal length estimated against the mesh: %s", how)
    return VideoIntrinsics(cam, "estimated" + (" from EXIF" if exif is not None else ""), how)


PX_REFERENCE_SIDE = 960
"""Frames up to this many pixels (longer side) keep the tracker's pixel thresholds; larger ones scale them."""


def mesh_tracker_config(cfg, width: int, height: int, map_side: int = 640):
    """`cfg` (TrackerConfig) with its pixel thresholds scaled for frames larger than PX_REFERENCE_SIDE, and
    relocalisation SIFT detected at most at the rendered views' size.

    A map rendered from a mesh is as sharp as the mesh's texture or colours: its points carry the
    mesh's error, a fixed fraction of the view rather than a fixed number of pixels, so in a 2832-pixel
    photo they reproject several pixels off where a photo-based map's points are within one or two; and
    the frame's features at the renders' scale are the ones the map has.
    """
    from dataclasses import replace

    f = max(1.0, max(width, height) / PX_REFERENCE_SIDE)
    # errors spread over the whole RANSAC window (a relocalisation's is 1.5 x reproj_px) have an RMS of
    # about 0.6 x its size: the cap sits there rather than at the photo maps' tighter 2 px
    rms = max(cfg.max_rms_px, 0.6 * 1.5 * cfg.reproj_px) * f
    return replace(
        cfg,
        reproj_px=cfg.reproj_px * f,
        max_rms_px=rms,
        guided_radius_px=cfg.guided_radius_px * f,
        sift_max_side=min(cfg.sift_max_side, map_side),
    )


def mesh_caster(mesh_path: Path):
    """The mesh's triangles as a `view.raycast.MeshCaster` (the tracker lifts new features onto it)."""
    import trimesh

    return MeshCaster.from_trimesh(trimesh.Trimesh(*triangles(load_mesh(mesh_path)), process=False))


def run_mesh_tracking(
    mesh_path: Path,
    source: FrameSource,
    cfg: TrackConfig,
    poses_path: Path,
    map_dir: Path | None = None,
    map_cfg: MeshMapConfig | None = None,
    rebuild: bool = False,
    states_path: Path | None = None,
) -> tuple[TrackingResult, MeshMap, VideoIntrinsics]:
    """`occlusar track VIDEO --mesh MESH`: the mesh's map (built or reused), the frames' intrinsics, a pose
    per frame (TUM, world_from_cam in the mesh's frame) written to `poses_path` (states CSV to `states_path`).
    With `cfg.tracker.lift`, features are lifted onto the mesh itself."""
    ws = open_map_dir(mesh_path, map_dir)
    mm = build_mesh_map(mesh_path, ws, map_cfg, force=rebuild)
    try:
        intr = video_intrinsics(mm.tmap, source, cfg.intrinsics, cfg.estimate_focal)
    except StageFailed as e:
        note = blur_note(load_mesh(mm.source), mm.source)
        raise StageFailed(f"{e}" + (f" ({note})" if note else "")) from e
    run_cfg = TrackConfig(
        intrinsics=intr.camera,
        estimate_focal=False,
        focal_frames=cfg.focal_frames,
        tracker=mesh_tracker_config(cfg.tracker, source.width, source.height, int(max(mm.tmap.camera_size))),
    )
    caster = partial(mesh_caster, mesh_path) if cfg.tracker.lift else None  # read when lifting is first needed
    res = run_tracking(None, source, run_cfg, tmap=mm.tmap, mesh=caster)
    s = res.stats()
    if s["frames"] and s["lost"] == s["frames"]:  # nothing written: one line saying why, if the mesh tells
        note = blur_note(load_mesh(mm.source), mm.source)
        raise StageFailed(
            f"no frame of {source.path} localised against mesh {mesh_path}"
            + (f": {note}" if note else " (does the video show it? are the intrinsics right?)")
        )
    write_poses(poses_path, res)
    if states_path is not None:
        remove_leftovers(states_path, "poses")  # a text file, as the poses
        write_states(states_path, res.poses)
    return res, mm, intr


def track_command(
    video: Path,
    mesh: Path,
    workspace: Path | None,
    poses_path: Path,
    camera: Camera | None,
    fps: float,
    estimate_focal: bool,
    smooth: bool,
    rebuild_map: bool,
    map_dir: Path | None,
    map_directions: int,
    states_path: Path | None = None,
    lift: bool = True,
) -> list[tuple[str, object]]:
    """`occlusar track VIDEO --mesh MESH`: run it and return the summary rows."""
    if workspace is not None:
        raise InputError("give either -w WORKSPACE or --mesh MESH, not both (--mesh tracks against the mesh alone)")
    source = open_frames(video, fps=fps)
    cfg = TrackConfig(intrinsics=camera, estimate_focal=estimate_focal, tracker=TrackerConfig(smooth=smooth, lift=lift))
    res, mm, intr = run_mesh_tracking(
        mesh, source, cfg, poses_path, map_dir, MeshMapConfig(directions=map_directions), rebuild_map, states_path
    )
    s = res.stats()
    n = s["frames"]
    built = (
        f"built from {mm.stats['views_used']}/{mm.stats['views_rendered']} rendered views in {mm.seconds:.1f} s"
        if mm.built
        else "reused"
    )
    return [
        ("frames tracked", f"{n - s['lost']}/{n}"),
        ("tracked", s["tracked"]),
        ("relocalised", s["relocalised"]),
        ("lost (no pose)", f"{s['lost']} ({100 * s['lost'] / n:.1f} %)"),
        ("median inliers / reprojection", f"{s['median_inliers']:.0f} / {s['median_reproj_px']:.2f} px"),
        ("intrinsics from", intr.source + (f" ({intr.detail})" if intr.detail else "")),
        ("intrinsics fx fy cx cy", " ".join(f"{v:.1f}" for v in res.camera.params())),
        ("mesh map", f"{mm.tmap.n_points} points, {built}" + (f" of {mm.source}" if mm.source != mesh else "")),
        ("map file", mm.path),
        ("states", summary_line(res.states)),
        (
            "lifted onto the mesh",
            f"{s['lifted_points_used']} points used ({s['lifted_points']} lifted)" if s["lifting"] else "off",
        ),
        ("speed", f"{s['fps']:.1f} fps (tracking alone {n / max(res.track_s, 1e-9):.1f} fps)"),
        ("poses", poses_path),
    ] + ([("states file", states_path)] if states_path else [])
