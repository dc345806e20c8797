"""`occlusar track`: a camera pose for every frame of a video of the reconstructed scene."""

from __future__ import annotations

from pathlib import Path

import click

from ..camera import COLMAP, intrinsics_help
from ..console import summary


@click.command("track")
@click.argument("video", type=click.Path(path_type=Path))
@click.option(
    "-w",
    "--workspace",
    type=click.Path(path_type=Path),
    help="Workspace with a reconstruction (sparse/ and database.db); or give --mesh instead.",
)
@click.option(
    "--mesh",
    type=click.Path(path_type=Path),
    help="Track against this mesh alone, no workspace: an OBJ with its texture (MTL + image) or a "
    "mesh with vertex colours, from any tool. Poses are in the mesh's frame.",
)
@click.option(
    "--map-dir",
    type=click.Path(path_type=Path),
    help="With --mesh: folder of the map rendered from the mesh, reused by later runs "
    "[default: MESH_occlusar_map/ beside the mesh].",
)
@click.option(
    "--map-directions",
    type=click.IntRange(4),
    default=32,
    show_default=True,
    help="With --mesh: view directions around the mesh the map is rendered from (x4 distances).",
)
@click.option(
    "--poses",
    "poses_path",
    type=click.Path(path_type=Path),
    required=True,
    help="Output TUM file: 't tx ty tz qx qy qz qw' = world_from_cam per frame (OpenCV axes), nan = lost.",
)
@click.option("--intrinsics", help=intrinsics_help(COLMAP, "the reconstruction's camera scaled to the frames."))
@click.option("--fps", type=float, default=30.0, show_default=True, help="Frame rate of a folder of frames.")
@click.option(
    "--estimate-focal",
    is_flag=True,
    help="Fit the video's focal length on its first frames (another "
    "camera or zoom than the photos); ignored with --intrinsics.",
)
@click.option("--smooth", is_flag=True, help="Smooth the poses (adaptive constant-velocity filter, no lag).")
@click.option("--rebuild-map", is_flag=True, help="Rebuild the tracking map even if it is up to date.")
@click.option(
    "--states",
    "states_path",
    type=click.Path(path_type=Path),
    help="Output CSV of the tracking state per frame: frame,state,inliers,rms_px with state TRACKED, "
    "LIMITED (few or bunched inliers) or LOST.",
)
@click.option(
    "--lift/--no-lift",
    default=True,
    show_default=True,
    help="Lift video features onto the scene mesh where the map's points are few.",
)
def command(
    video,
    workspace,
    mesh,
    map_dir,
    map_directions,
    poses_path,
    intrinsics,
    fps,
    estimate_focal,
    smooth,
    rebuild_map,
    states_path,
    lift,
):
    """Track VIDEO (a video file or a folder of frames) against the workspace's reconstruction, or against a
    textured or coloured mesh alone (--mesh)."""
    from ..camera import parse_intrinsics
    from ..errors import InputError
    from ..track.map import build_tracking_map
    from ..track.run import TrackConfig, run_track_video
    from ..track.states import summary_line
    from ..track.tracker import TrackerConfig
    from ..video_io import open_frames
    from ..workspace import Workspace

    camera = parse_intrinsics(intrinsics, COLMAP) if intrinsics else None  # fails before any work
    if mesh is not None:
        from ..track.mesh_track import track_command

        return summary(
            "track (mesh alone)",
            track_command(
                video,
                mesh,
                workspace,
                poses_path,
                camera,
                fps,
                estimate_focal,
                smooth,
                rebuild_map,
                map_dir,
                map_directions,
                states_path,
                lift,
            ),
        )
    if workspace is None:
        raise InputError("give -w WORKSPACE (a reconstruction) or --mesh MESH (a textured or coloured mesh)")
    if not Path(workspace).is_dir():
        raise InputError(f"workspace {workspace} does not exist; run `occlusar reconstruct` first")
    ws = Workspace(workspace)
    tmap = build_tracking_map(ws, force=rebuild_map)
    source = open_frames(video, fps=fps)
    cfg = TrackConfig(intrinsics=camera, estimate_focal=estimate_focal, tracker=TrackerConfig(smooth=smooth, lift=lift))
    res = run_track_video(ws, source, cfg, poses_path, tmap=tmap, states_path=states_path)
    s = res.stats()
    n = s["frames"]
    keyframes = [("keyframes (posed by the reconstruction)", s["keyframes"])] if s.get("keyframes") else []
    summary(
        "track",
        [
            ("frames tracked", f"{n - s['lost']}/{n}"),
            *keyframes,
            ("tracked", s["tracked"]),
            ("relocalised", s["relocalised"]),
            ("lost (no pose)", f"{s['lost']} ({100 * s['lost'] / n:.1f} %)"),
            ("median inliers / reprojection", f"{s['median_inliers']:.0f} / {s['median_reproj_px']:.2f} px"),
            ("intrinsics fx fy cx cy", " ".join(f"{v:.1f}" for v in res.camera.params())),
            ("states", summary_line(res.states)),
            (
                "lifted onto the mesh",
                f"{s['lifted_points_used']} points used ({s['lifted_points']} lifted)" if s["lifting"] else "off",
            ),
            ("speed", f"{s['fps']:.1f} fps (tracking alone {n / max(res.track_s, 1e-9):.1f} fps)"),
            ("poses", poses_path),
        ]
        + ([("states file", states_path)] if states_path else []),
    )
