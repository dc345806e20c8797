"""`occlusar composite`: draw virtual OBJ objects into a video, hidden where the real scene is nearer."""

from __future__ import annotations

from pathlib import Path

import click

from ..camera import COLMAP, intrinsics_help, parse_intrinsics
from ..composite.config import DEFAULT_DEPTH_BIAS, DEFAULT_OCCLUDER_FACES, CompositeConfig
from ..composite.inputs import default_output
from ..composite.light_pass import resolve_light
from ..composite.run import run_composite
from ..console import summary
from ..errors import InputError
from ..track.tracker import TrackerConfig
from ..video_io import is_rgbd_folder
from ._placement_options import placement_requests, placements_from_options


@click.command("composite")
@click.argument("video", type=click.Path(path_type=Path))
@click.option(
    "--virtual",
    "virtual",
    multiple=True,
    required=True,
    type=click.Path(path_type=Path),
    help="OBJ to draw (MTL/textures beside it); repeat for several. Its coordinates are scene "
    "coordinates unless it is placed with --at.",
)
@click.option(
    "-w",
    "--workspace",
    type=click.Path(path_type=Path),
    help="Workspace with the scene mesh (mesh/scene.ply) and tracking map [default: the one "
    "workspace under ./occlusar_ws/].",
)
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    help="Output video (.mp4); any other name writes a folder of PNG frames [default: VIDEO_occlusar.mp4 "
    "beside VIDEO; an existing file is kept unless --overwrite].",
)
@click.option(
    "--masks",
    "masks_dir",
    type=click.Path(path_type=Path),
    help="Write DIR/000000.png...: 255 where a virtual pixel is visible after occlusion.",
)
@click.option(
    "--poses",
    "poses_out",
    type=click.Path(path_type=Path),
    help="Write the per-frame world_from_cam used (TUM; nan = no pose).",
)
@click.option(
    "--poses-in",
    type=click.Path(path_type=Path),
    help="Use these poses (TUM world_from_cam per frame, nan = lost) instead of tracking.",
)
@click.option(
    "--compare",
    type=click.Path(path_type=Path),
    help="Also write a side-by-side video: without | with occlusion handling.",
)
@click.option("--intrinsics", help=intrinsics_help(COLMAP, "the reconstruction's camera scaled to the frames."))
@click.option(
    "--mesh",
    type=click.Path(path_type=Path),
    help="Occluder mesh instead of the workspace's; without "
    "a workspace, the mesh alone: tracked against (it needs a texture or vertex colours) and the "
    "occluder, its frame the scene frame (--at x,y,z in its coordinates).",
)
@click.option(
    "--map-dir",
    type=click.Path(path_type=Path),
    help="With --mesh and no workspace: folder of the "
    "tracking map rendered from the mesh, reused by later runs [default: MESH_occlusar_map/ beside it].",
)
@click.option("--position", multiple=True, help="x,y,z added to the OBJ's coordinates (once, or once per OBJ).")
@click.option("--rotation", multiple=True, help="rx,ry,rz degrees about the OBJ origin (extrinsic x, y, z).")
@click.option("--scale", multiple=True, type=float, help="Uniform scale about the OBJ origin.")
@click.option(
    "--placement",
    type=click.Path(path_type=Path),
    help="JSON placement (one for all, or keyed by OBJ file name); composes with the options above.",
)
@click.option(
    "--at",
    "at",
    multiple=True,
    help="Stand the object on a real surface (once, or once per OBJ). PHOTO:u,v ray casts pixel (u, v) "
    "of a reconstructed photo (its file name; pixel coordinates in the photo file, COLMAP pixel "
    "convention: the top-left pixel's centre is (0.5, 0.5), so column c, row r is c+0.5, r+0.5) onto "
    "the scene mesh; x,y,z is a point in scene coordinates. The object's origin (see --anchor) goes "
    "there, upright along the scene's up (+z). Order: the OBJ conventions, then --position/--rotation/"
    "--scale/--placement (about the origin, scene units), then --yaw, then --at.",
)
@click.option(
    "--yaw",
    multiple=True,
    type=float,
    help="Degrees about the scene's up (+z) through the --at point (or the origin), counter-clockwise seen from above.",
)
@click.option(
    "--obj-up",
    multiple=True,
    type=click.Choice(["y", "z"]),
    help="The OBJ's up axis: y (Blender, Maya and most downloaded OBJ files) or z. Default: y with --at; "
    "without --at, z: the OBJ's coordinates are scene coordinates, as with no placement option.",
)
@click.option(
    "--obj-units",
    multiple=True,
    type=click.Choice(["m", "cm", "mm"]),
    help="Length unit of the OBJ, converted to metres [default: m] (the scene is metric when "
    "reconstructed with a marker or control points; otherwise in reconstruction units).",
)
@click.option(
    "--anchor",
    multiple=True,
    type=click.Choice(["origin", "base"]),
    help="What stands on --at: the OBJ's origin [default], or the centre of the bottom of its bounding "
    "box (for models not built around their base).",
)
@click.option(
    "--preview",
    type=click.Path(path_type=Path),
    help="Write one PNG of the placed objects, occluded by the scene, over the --at photo (or the first "
    "video frame), and stop: a check of the placement before compositing a long video.",
)
@click.option("--no-occlusion", is_flag=True, help="Draw the objects over everything (baseline).")
@click.option(
    "--depth-bias",
    type=float,
    default=DEFAULT_DEPTH_BIAS,
    show_default=True,
    help="Relative depth bias: virtual wins where Z_v < Z_real*(1+bias) (no z-fighting on contact).",
)
@click.option(
    "--depth-bias-abs",
    type=float,
    default=0.0,
    show_default=True,
    help="Absolute depth bias in reconstruction units, added to the relative one.",
)
@click.option(
    "--occlusion-pass",
    type=click.Choice(["depth-mask", "depth-test"]),
    default="depth-mask",
    show_default=True,
    help="depth-mask: scene drawn with the objects as a depth mask (anti-aliased "
    "occlusion edges; one pass, the faster); depth-test: scene depth compared per pixel (a second "
    "pass, one sample per pixel; needed for an absolute depth bias).",
)
@click.option(
    "--fps",
    type=float,
    help="Frame rate of a folder of frames [default: 30]; for an RGB-D folder, "
    "of the output [default: from its timestamps].",
)
@click.option(
    "--occluder-faces",
    type=int,
    default=DEFAULT_OCCLUDER_FACES,
    show_default=True,
    help="Decimate the scene mesh to at most this many triangles for the depth mask (0 = as it is).",
)
@click.option(
    "--preset",
    "encoder_preset",
    type=click.Choice(["ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow"]),
    default="superfast",
    show_default=True,
    help="libx264 preset of the output video (CRF 18): faster presets write larger files.",
)
@click.option(
    "--estimate-focal",
    is_flag=True,
    help="Fit the video's focal length on its first frames before "
    "tracking (another camera or zoom than the photos); not with --intrinsics or --poses-in.",
)
@click.option(
    "--overwrite",
    is_flag=True,
    help="Replace existing outputs (only files of the kinds this command "
    "writes: a video, PNG frames or masks, a TUM poses file; anything else is still refused).",
)
@click.option("--force", is_flag=True, help="Redo even if the same composite was already made.")
@click.option(
    "--states",
    "states_path",
    type=click.Path(path_type=Path),
    help="Output CSV of the tracking state per frame: frame,state,inliers,rms_px (TRACKED, LIMITED, "
    "LOST); with the tracker only.",
)
@click.option(
    "--edge-refine/--no-edge-refine",
    default=True,
    show_default=True,
    help="Snap occlusion edges (the scene mesh's outline over the objects) to the frame's colour edges.",
)
@click.option(
    "--light",
    "light",
    default="auto",
    show_default=True,
    metavar="auto|headlight|FILE",
    help="The objects' light: auto = the workspace's light.json (reconstruct's light stage), else the "
    "headlight; headlight = fixed, from the camera; or a light.json file.",
)
@click.option(
    "--light-dir",
    default=None,
    metavar="X,Y,Z",
    help="The key light's direction (towards the light, world frame), replacing the estimate's.",
)
@click.option(
    "--shadows/--no-shadows",
    default=True,
    show_default=True,
    help="Draw the objects' shadows on the real scene (the key light's, and a contact shadow).",
)
@click.option(
    "--lift/--no-lift",
    default=True,
    show_default=True,
    help="Lift video features onto the scene mesh while tracking where the map's points are few.",
)
@click.option(
    "--moving",
    type=click.Choice(["auto", "on", "off"]),
    default="auto",
    show_default=True,
    help="Things the photos never saw (a person, a door) hide the objects where they are nearer: each "
    "frame is compared with the textured reconstruction near the objects. auto: when the scene mesh "
    "has a texture or vertex colours (else a warning); on: required; off: the scene mesh alone hides.",
)
@click.option(
    "--moving-masks",
    type=click.Path(path_type=Path),
    help="Write DIR/000000.png...: the matte of the moving things found near the objects, per frame "
    "(a garbage matte for Nuke or Blender).",
)
def command(
    video,
    virtual,
    workspace,
    output,
    masks_dir,
    poses_out,
    poses_in,
    compare,
    intrinsics,
    mesh,
    map_dir,
    position,
    rotation,
    scale,
    placement,
    no_occlusion,
    depth_bias,
    depth_bias_abs,
    occlusion_pass,
    fps,
    occluder_faces,
    encoder_preset,
    estimate_focal,
    overwrite,
    force,
    at,
    yaw,
    obj_up,
    obj_units,
    anchor,
    preview,
    states_path,
    lift,
    edge_refine,
    light,
    light_dir,
    shadows,
    moving,
    moving_masks,
):
    """Composite virtual OBJ objects into VIDEO, occluded by the reconstructed scene (depth only).

    VIDEO is a video file or a folder of frames; an RGB-D folder (depth.txt, or color/ + depth/)
    is composited with its sensor depth as the occluder.
    """
    virtual = [Path(v) for v in virtual]
    cfg = CompositeConfig(
        video=Path(video),
        virtual=virtual,
        workspace=workspace,
        map_dir=map_dir,
        output=Path(output) if output is not None else default_output(Path(video)),
        placements=placements_from_options(virtual, position, rotation, scale, placement),
        placement_requests=placement_requests(len(virtual), at, yaw, obj_up, obj_units, anchor),
        masks_dir=masks_dir,
        poses_out=poses_out,
        compare=compare,
        states=states_path,
        preview=preview,
        poses_in=poses_in,
        intrinsics=parse_intrinsics(intrinsics, COLMAP) if intrinsics else None,
        estimate_focal=estimate_focal,
        tracker=TrackerConfig(lift=lift),
        mesh=mesh,
        occlusion=not no_occlusion,
        depth_bias_rel=depth_bias,
        depth_bias_abs=depth_bias_abs,
        occlusion_pass=occlusion_pass,
        fps=fps,
        encoder_preset=encoder_preset,
        occluder_faces=occluder_faces,
        edge_refine=edge_refine,
        overwrite=overwrite,
        force=force,
        light=light,
        light_dir=light_dir,
        shadows=shadows,
        moving=moving,
        moving_masks=moving_masks,
    )
    if moving_masks is not None and is_rgbd_folder(Path(video)):
        raise InputError(
            "--moving-masks: an RGB-D composite finds no mattes, its sensor depth already hides "
            "what moves in front of the objects"
        )
    if light not in ("auto", "headlight") or light_dir is not None:  # a bad file or direction: one line, early
        resolve_light(light, light_dir, None)
    if preview is not None:
        from ..composite.preview import run_preview  # PIL: only for the preview image, not a video's first frame

        summary("composite preview", list(run_preview(cfg).items()))
        return
    _summary(run_composite(cfg))


def _summary(res) -> None:
    s = res.stats
    rows = [tuple(s["pose_summary"])] if "pose_summary" in s else []
    rows += [
        ("frames", s["frames"]),
        ("frames without pose (passed through)", s["lost_frames"]),
        ("frames with virtual pixels visible", s.get("frames_with_visible_objects", "-")),
        ("occlusion", s.get("occlusion_pass", "-")),
        ("speed", f"{s['fps']} fps ({s['wall_s']} s)"),
    ]
    if "seconds" in s:
        rows.append(("time split (s)", ", ".join(f"{k} {v}" for k, v in s["seconds"].items())))
    if s.get("tracking", {}).get("intrinsics_from"):
        rows.append(("intrinsics from", s["tracking"]["intrinsics_from"]))
    rows.append(("output", res.output))
    if "states" in s.get("tracking", {}):
        c = s["tracking"]["states"]
        rows.append(
            (
                "tracking states",
                f"TRACKED {c['TRACKED']}, LIMITED {c['LIMITED']}, LOST {c['LOST']}; "
                f"lifted points used {s['tracking']['lifted_points_used']}"
                if s["tracking"]["lifting"]
                else f"TRACKED {c['TRACKED']}, LIMITED {c['LIMITED']}, LOST {c['LOST']}; no lifting",
            )
        )
    rows += [
        (k, v)
        for k, v in (
            ("masks", res.masks_dir),
            ("poses", res.poses_out),
            ("comparison", res.compare),
            ("states", res.states),
        )
        if v is not None
    ]
    if s.get("objects_never_in_view"):
        rows.append(("WARNING outside every frame", ", ".join(s["objects_never_in_view"])))
    rows += _moving_rows(s)
    rows += [("WARNING", w) for w in s.get("warnings", [])]
    title = (
        "composite"
        + (" (RGB-D, sensor depth)" if s.get("rgbd") else "")
        + (" (skipped: unchanged)" if res.skipped else "")
    )
    summary(title, rows)


def _moving_rows(s: dict) -> list[tuple]:
    """The summary's lines about moving occluders (things not in the reconstruction)."""
    if s.get("rgbd"):
        return [("moving occluders", "handled by the sensor depth (a person in front is nearer in it)")]
    m = s.get("passes", {}).get("moving")
    if m is None:
        return [("moving occluders", "off")]
    rows = [
        (
            "moving occluders",
            f"in front of a virtual object in {m['frames_in_front']} frames, hid "
            f"{m['hidden_virtual_px']} virtual pixels (something found in "
            f"{m['frames_with_movers']} frames; {m['seconds']} s)",
        )
    ]
    if m.get("masks"):
        rows.append(("moving masks", m["masks"]))
    return rows
