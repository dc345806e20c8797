"""`occlusar export`: the tracked camera, the scene mesh and the placed objects for Blender, Nuke, glTF, nerfstudio."""

from __future__ import annotations

from pathlib import Path

import click

from ..camera import COLMAP, intrinsics_help
from ..console import summary
from . import composite
from ._placement_options import placed_from_options, placements_from_options

# Placement: composite's own options (the same click objects, so the same names, help and defaults), resolved
# by the same code: an object exported here stands where composite draws it.
PLACEMENT_OPTIONS = ("position", "rotation", "scale", "placement", "at", "yaw", "obj_up", "obj_units", "anchor")


@click.command("export")
@click.option(
    "-w",
    "--workspace",
    type=click.Path(path_type=Path),
    required=True,
    help="Workspace with the scene mesh (the textured one when the texture stage ran, else "
    "mesh/scene.obj) and the reconstruction.",
)
@click.option(
    "--poses",
    type=click.Path(path_type=Path),
    required=True,
    help="TUM poses of the video (world_from_cam per frame, nan = no pose), as `occlusar track` and "
    "`composite --poses` write them.",
)
@click.option(
    "--video",
    type=click.Path(path_type=Path),
    help="The video (file or folder of frames): Blender's movie clip and plate, the frames' size, the "
    "images of --transforms.",
)
@click.option(
    "--virtual",
    multiple=True,
    type=click.Path(path_type=Path),
    help="OBJ to place in the scene (repeat for several); placed by the options below, as in composite.",
)
@click.option(
    "--intrinsics",
    help=intrinsics_help(
        COLMAP,
        "the camera recorded in the --poses file (composite "
        "writes the one it used, a fitted --estimate-focal included), else the reconstruction's camera "
        "scaled to the video.",
    ),
)
@click.option("--mesh", type=click.Path(path_type=Path), help="Scene mesh instead of the workspace's.")
@click.option("--fps", type=float, help="Frame rate [default: the video's, else from the pose file's times].")
@click.option(
    "--blender",
    type=click.Path(path_type=Path),
    help="Write a Python script that builds the scene in Blender: `blender --background --python FILE` "
    "(add --save-blend) or Run Script in Blender's Text Editor.",
)
@click.option(
    "--save-blend",
    type=click.Path(path_type=Path),
    help="Also run Blender on the --blender script to save this .blend (needs `blender` on PATH).",
)
@click.option(
    "--shadow-catcher",
    is_flag=True,
    help="In Blender, the scene mesh catches the objects' shadows (Cycles) instead of a plain holdout.",
)
@click.option(
    "--light",
    default="auto",
    show_default=True,
    help="The scene's light for Blender (sun / point lamp, the world's colour) and glTF (KHR_lights_punctual): "
    "auto = the workspace's light.json (the light stage), none, or a light.json file.",
)
@click.option(
    "--chan",
    type=click.Path(path_type=Path),
    help="Write Nuke's camera channel file: frame tx ty tz rx ry rz vfov (y up, rotation order ZXY, degrees).",
)
@click.option(
    "--gltf",
    type=click.Path(path_type=Path),
    help="Write a binary glTF (.glb): scene mesh, objects and the animated camera (+y up, seconds).",
)
@click.option(
    "--transforms",
    type=click.Path(path_type=Path),
    help="Write nerfstudio's transforms.json (and, with --video, the posed frames in images/ beside it).",
)
@click.option(
    "--sensor-width",
    type=click.FloatRange(min=0.1),
    default=36.0,
    show_default=True,
    help="Camera sensor width in mm for Blender's lens (only lens / sensor matters for the image).",
)
@click.option(
    "--moving-masks",
    type=click.Path(path_type=Path),
    help="The mattes `composite --moving-masks` wrote (one PNG per frame): in the --blender scene's "
    "compositor the video shows where they are white (things in front of the objects the photos never saw).",
)
@click.option("--overwrite", is_flag=True, help="Replace existing output files.")
def command(
    workspace,
    poses,
    video,
    virtual,
    intrinsics,
    mesh,
    fps,
    blender,
    save_blend,
    shadow_catcher,
    light,
    chan,
    gltf,
    transforms,
    sensor_width,
    moving_masks,
    overwrite,
    position,
    rotation,
    scale,
    placement,
    at,
    yaw,
    obj_up,
    obj_units,
    anchor,
):
    """Export the tracked camera of a video, the scene mesh and placed virtual objects to other tools.

    Blender (--blender script), Nuke (--chan), glTF (--gltf) and nerfstudio (--transforms); frame 1 of the
    animations is the video's first frame.
    """
    from ..camera import parse_intrinsics
    from ..errors import InputError
    from ..export.stage import ExportConfig, run_export
    from ..workspace import Workspace

    camera = parse_intrinsics(intrinsics, COLMAP) if intrinsics else None
    if not Path(workspace).is_dir():
        raise InputError(f"workspace {workspace} does not exist; run `occlusar reconstruct` first")
    ws = Workspace(workspace)
    cfg = ExportConfig(
        poses=Path(poses),
        video=video,
        virtual=[Path(v) for v in virtual],
        mesh=mesh,
        intrinsics=camera,
        fps=fps,
        blender=blender,
        save_blend=save_blend,
        shadow_catcher=shadow_catcher,
        light=light,
        chan=chan,
        gltf=gltf,
        transforms=transforms,
        sensor_width_mm=sensor_width,
        overwrite=overwrite,
        moving_masks=moving_masks,
    )
    if cfg.virtual:
        cfg.placements = placements_from_options(cfg.virtual, position, rotation, scale, placement)
        cfg.placements = placed_from_options(ws, cfg, at, yaw, obj_up, obj_units, anchor)
    res = run_export(ws, cfg)
    s = res.stats
    rows = [
        ("frames with a pose", f"{s['frames_with_pose']}/{s['frames']} at {s['fps']:g} fps"),
        (
            "intrinsics fx fy cx cy (COLMAP)",
            " ".join(f"{v:g}" for v in s["intrinsics_colmap"])
            + f", {s['size'][0]}x{s['size'][1]} (from {s['intrinsics_from']})",
        ),
        (
            "Blender lens",
            f"{s['blender_lens_mm']:.4f} mm on {sensor_width:g} mm, shift "
            f"{s['blender_shift'][0]:.6f} {s['blender_shift'][1]:.6f}",
        ),
        ("vertical field of view", f"{s['vfov_deg']:.4f} deg"),
        (
            "principal point offset",
            f"{s['intrinsics_colmap'][2] - s['size'][0] / 2:+.2f} "
            f"{s['intrinsics_colmap'][3] - s['size'][1] / 2:+.2f} px from the image centre (Blender: lens shift; "
            "a .chan file cannot carry it)",
        ),
        ("scene mesh", "-" if s["mesh"] is None else s["mesh"] + (" (textured)" if s["mesh_textured"] else "")),
        ("units", f"{s['units']} (scene frame: {s['scene_frame']})"),
    ]
    if blender or gltf:
        keys = ", ".join(s["light_keys"]) or "ambient only"
        rows.append(("light", f"{s['light']}" + ("" if s["light"].startswith("none") else f" ({keys})")))
    rows += [(k, v) for k, v in res.outputs.items()]
    summary("export", rows)


command.params.extend(p for p in composite.command.params if p.name in PLACEMENT_OPTIONS)
