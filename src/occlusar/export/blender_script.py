"""`--blender scene.py`: one Python script that builds the tracked scene in Blender (3.2 or later, bpy only).

The script carries its data (camera per frame, intrinsics, file paths, placements) as JSON and, run with
`blender --background --python scene.py` or from Blender's Text Editor (Run Script), builds:

- the scene mesh (textured when the workspace has one, else with its vertex colours) as a holdout, so
  rendered objects are hidden behind real surfaces (or, with `shadow_catcher`, a Cycles shadow catcher);
- the camera "occlusar_camera", keyed on every frame (1 = the video's first frame): lens and horizontal
  sensor fit from fx, the principal point's offset as lens shift, fy / fx as the render's pixel aspect;
  frames without a pose hold the last pose as keys of type 'MOVING_HOLD', the camera's custom property
  "occlusar_tracked" is keyed 0 there, the virtual objects are hidden from the render, and a timeline
  marker "no pose" starts each such run;
- the video as a movie clip: the camera's background and, behind the transparent render, the
  compositor's plate; with composite's --moving-masks mattes, the plate shows where they are white
  (things the photos never saw, in front of the objects);
- the virtual OBJs at their placement (the same world_from_object as composite's);
- the scene's light (`--light`, `export.light`): a sun or point lamp per key light and the world's colour
  from the ambient (a gradient over directions), so the objects and the shadow catcher are lit as in
  composite; without a light, one default sun.

Blender's world is the scene frame (z up) with no change of axes; OBJ files import with forward +y, up +z,
so their coordinates stay scene coordinates.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..video_io import open_frames
from .cameras import DEFAULT_SENSOR_MM, blender_lens, gl_world_from_cam
from .light import blender_light
from .scene import ExportScene


def script_data(
    scene: ExportScene,
    save_blend: Path | None = None,
    shadow_catcher: bool = False,
    sensor_width_mm: float = DEFAULT_SENSOR_MM,
    moving_masks: list[Path] | None = None,
) -> dict:
    """The JSON data the script builds the scene from (absolute paths; matrices row-major). `moving_masks`:
    the mattes of composite --moving-masks, one PNG per frame (the compositor shows the plate there)."""
    tr = scene.track
    lens = blender_lens(tr.camera, sensor_width_mm)
    frames = []
    for f, ok, T in zip(tr.frame_numbers, tr.tracked, tr.world_from_cam):
        frames.append([int(f), bool(ok), gl_world_from_cam(T).ravel().tolist() if ok else None])
    return {
        "frames": frames,
        "fps": tr.fps,
        "lens": {
            k: getattr(lens, k)
            for k in (
                "lens_mm",
                "sensor_width_mm",
                "shift_x",
                "shift_y",
                "pixel_aspect_x",
                "pixel_aspect_y",
                "width",
                "height",
            )
        },
        "intrinsics_colmap": list(tr.camera.params()),
        "mesh": None if scene.mesh is None else str(Path(scene.mesh).resolve()),
        "mesh_textured": scene.mesh_textured,
        "video": None if scene.video is None else str(_clip_path(Path(scene.video))),
        "objects": [
            {
                "name": o.name,
                "path": str(Path(o.path).resolve()),
                "world_from_object": np.asarray(o.world_from_object, float).ravel().tolist(),
            }
            for o in scene.objects
        ],
        "metric": scene.metric,
        "shadow_catcher": bool(shadow_catcher),
        "moving_masks": None if not moving_masks else [str(Path(moving_masks[0]).resolve()), len(moving_masks)],
        "light": None if scene.light is None else blender_light(scene.light, _centre(scene)),
        "save_blend": None if save_blend is None else str(Path(save_blend).resolve()),
    }


def _centre(scene: ExportScene) -> np.ndarray:
    """(3,) where a sun lamp is put (Blender ignores a sun's position): the objects' mean origin, else 0."""
    if not scene.objects:
        return np.zeros(3)
    return np.mean([np.asarray(o.world_from_object, float)[:3, 3] for o in scene.objects], axis=0)


def _clip_path(video: Path) -> Path:
    """What Blender loads as a movie clip: the video file, or the first image of a folder of frames."""
    if not video.is_dir():
        return video.resolve()
    return (video / open_frames(video).frame_names()[0]).resolve()


def write_blender_script(path: Path, data: dict) -> None:
    """Write the script (the template below with `data` embedded) to `path`, atomically."""
    text = _TEMPLATE.replace("__OCCLUSAR_DATA__", repr(json.dumps(data)))
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)


_TEMPLATE = r'''"""Scene written by `occlusar export`: the tracked camera, the plate, the scene mesh as a holdout, the objects.

Run:  blender --background --python THIS_FILE     (or open it in Blender's Text Editor and press Run Script)
Frame 1 is the video's first frame. Frames without a tracked pose hold the last pose (keys of type
'MOVING_HOLD', camera property "occlusar_tracked" = 0, virtual objects hidden, timeline marker "no pose").
"""
import json
import os

import bpy
from mathutils import Matrix

DATA = json.loads(__OCCLUSAR_DATA__)


def find(path):
    """The file at its absolute path, else the file of that name beside this script."""
    if path is None or os.path.exists(path):
        return path
    here = os.path.dirname(os.path.abspath(globals().get("__file__", "")))
    alt = os.path.join(here, os.path.basename(path))
    return alt if os.path.exists(alt) else path


def remove_startup_objects():
    """The factory startup's cube, light and camera, only in an unsaved file."""
    if bpy.data.filepath:
        return
    for name in ("Cube", "Light", "Camera"):
        ob = bpy.data.objects.get(name)
        if ob is not None:
            bpy.data.objects.remove(ob, do_unlink=True)


def collection():
    col = bpy.data.collections.new("occlusar")
    bpy.context.scene.collection.children.link(col)
    return col


def move_to(objects, col):
    for ob in objects:
        for c in list(ob.users_collection):
            c.objects.unlink(ob)
        col.objects.link(ob)


def import_mesh(path):
    """Objects of an OBJ (forward +y, up +z: coordinates kept as they are) or a PLY."""
    bpy.ops.object.select_all(action="DESELECT")
    if path.lower().endswith(".ply"):
        if "ply_import" in dir(bpy.ops.wm):  # Blender 4's PLY importer; 3.x has the add-on's
            bpy.ops.wm.ply_import(filepath=path)
        else:
            bpy.ops.import_mesh.ply(filepath=path)
    else:
        bpy.ops.wm.obj_import(filepath=path, forward_axis="Y", up_axis="Z")
    return list(bpy.context.selected_objects)


def vertex_colour_material(ob):
    """A material showing the mesh's first colour attribute (the reconstruction's vertex colours)."""
    attrs = ob.data.color_attributes
    if not len(attrs):
        return
    mat = bpy.data.materials.new("occlusar_vertex_colours")
    mat.use_nodes = True
    nodes = mat.node_tree.nodes
    attr = nodes.new("ShaderNodeVertexColor")
    attr.layer_name = attrs[0].name
    mat.node_tree.links.new(attr.outputs["Color"], nodes["Principled BSDF"].inputs["Base Color"])
    ob.data.materials.clear()
    ob.data.materials.append(mat)


def scene_settings(scene):
    lens = DATA["lens"]
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = lens["width"], lens["height"], 100
    r.pixel_aspect_x, r.pixel_aspect_y = lens["pixel_aspect_x"], lens["pixel_aspect_y"]
    fps = DATA["fps"]
    r.fps = max(1, int(round(fps)))
    r.fps_base = r.fps / fps
    scene.frame_start, scene.frame_end = DATA["frames"][0][0], DATA["frames"][-1][0]
    scene.frame_current = scene.frame_start
    scene.view_settings.view_transform = "Standard"  # the plate comes out as it went in (Filmic would tone-map it)
    scene.unit_settings.system = "METRIC" if DATA["metric"] else "NONE"
    scene.unit_settings.scale_length = 1.0


def keyed(id_data, path, index, frames, values, interpolation="LINEAR", types=None, group=None):
    """One F-curve of `path` with a key per frame (fast: no per-key operator call)."""
    ad = id_data.animation_data or id_data.animation_data_create()
    if ad.action is None:
        ad.action = bpy.data.actions.new(id_data.name + "_action")
    fc = ad.action.fcurves.new(path, index=index, action_group=group or "occlusar")
    fc.keyframe_points.add(len(frames))
    co = []
    for f, v in zip(frames, values):
        co += [float(f), float(v)]
    fc.keyframe_points.foreach_set("co", co)
    for i, k in enumerate(fc.keyframe_points):
        k.interpolation = interpolation
        if types is not None:
            k.type = types[i]
    fc.update()
    return fc


def camera(scene, col):
    lens = DATA["lens"]
    cam_data = bpy.data.cameras.new("occlusar_camera")
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.sensor_width = lens["sensor_width_mm"]
    cam_data.lens = lens["lens_mm"]
    cam_data.shift_x, cam_data.shift_y = lens["shift_x"], lens["shift_y"]
    cam = bpy.data.objects.new("occlusar_camera", cam_data)
    col.objects.link(cam)
    scene.camera = cam
    cam.rotation_mode = "XYZ"
    cam["occlusar_tracked"] = 1
    cam_data["occlusar_intrinsics_colmap"] = DATA["intrinsics_colmap"]  # fx fy cx cy, pixels
    frames = [f for f, _, _ in DATA["frames"]]
    first = next(m for _, ok, m in DATA["frames"] if ok)
    held, prev = Matrix([first[0:4], first[4:8], first[8:12], first[12:16]]), None
    locs, eulers, types = [], [], []
    for f, ok, m in DATA["frames"]:
        if ok:
            held = Matrix([m[0:4], m[4:8], m[8:12], m[12:16]])
        e = held.to_euler("XYZ", prev) if prev is not None else held.to_euler("XYZ")
        prev = e
        locs.append(held.to_translation())
        eulers.append(e)
        types.append("KEYFRAME" if ok else "MOVING_HOLD")
    for i in range(3):
        keyed(cam, "location", i, frames, [v[i] for v in locs], types=types, group="Object Transforms")
        keyed(cam, "rotation_euler", i, frames, [v[i] for v in eulers], types=types, group="Object Transforms")
    keyed(cam, '["occlusar_tracked"]', 0, frames, [1.0 if ok else 0.0 for _, ok, _ in DATA["frames"]], "CONSTANT")
    run_start = None
    for f, ok, _ in DATA["frames"] + [[None, True, None]]:
        if not ok and run_start is None:
            run_start = f
        elif ok and run_start is not None:
            scene.timeline_markers.new("no pose", frame=run_start)
            run_start = None
    return cam


def plate(scene, cam):
    """The video as a movie clip: the camera's background, and the plate behind the transparent render."""
    path = find(DATA["video"])
    if not path or not os.path.exists(path):
        return None
    clip = bpy.data.movieclips.load(path)
    clip.frame_start = scene.frame_start
    scene.active_clip = clip
    cam.data.show_background_images = True
    bg = cam.data.background_images.new()
    bg.source = "MOVIE_CLIP"
    bg.clip = clip
    bg.frame_method = "STRETCH"
    scene.render.film_transparent = True
    scene.use_nodes = True
    tree = scene.node_tree
    for n in list(tree.nodes):
        tree.nodes.remove(n)
    layers = tree.nodes.new("CompositorNodeRLayers")
    clip_node = tree.nodes.new("CompositorNodeMovieClip")
    clip_node.clip = clip
    over = tree.nodes.new("CompositorNodeAlphaOver")
    out = tree.nodes.new("CompositorNodeComposite")
    tree.links.new(clip_node.outputs["Image"], over.inputs[1])
    tree.links.new(layers.outputs["Image"], over.inputs[2])
    tree.links.new(over.outputs["Image"], out.inputs["Image"])
    mattes = DATA.get("moving_masks")
    if mattes and find(mattes[0]):
        # composite --moving-masks: where a thing the photos never saw is nearer, the plate shows (the
        # mix factor of the objects over the plate is 1 - matte)
        img = bpy.data.images.load(find(mattes[0]))
        img.source = "SEQUENCE"
        node = tree.nodes.new("CompositorNodeImage")
        node.image = img
        node.frame_duration = mattes[1]
        node.frame_start = scene.frame_start
        inv = tree.nodes.new("CompositorNodeMath")
        inv.operation = "SUBTRACT"
        inv.inputs[0].default_value = 1.0
        tree.links.new(node.outputs["Image"], inv.inputs[1])
        tree.links.new(inv.outputs["Value"], over.inputs[0])
    return clip


def scene_mesh(col):
    path = find(DATA["mesh"])
    if not path:
        return []
    obs = import_mesh(path)
    move_to(obs, col)
    for ob in obs:
        ob.name = "occlusar_scene_mesh"
        if not DATA["mesh_textured"]:
            vertex_colour_material(ob)
        if DATA["shadow_catcher"]:
            ob.is_shadow_catcher = True
        else:
            ob.is_holdout = True
    if DATA["shadow_catcher"]:
        bpy.context.scene.render.engine = "CYCLES"  # shadow catchers are Cycles-only
    return obs


def virtual_objects(col):
    frames = [f for f, _, _ in DATA["frames"]]
    hidden = [0.0 if ok else 1.0 for _, ok, _ in DATA["frames"]]
    out = []
    for o in DATA["objects"]:
        m = o["world_from_object"]
        M = Matrix([m[0:4], m[4:8], m[8:12], m[12:16]])
        obs = import_mesh(find(o["path"]))
        move_to(obs, col)
        for ob in obs:
            ob.matrix_world = M @ ob.matrix_world
            ob["occlusar_virtual"] = o["name"]
            if not all(ok for _, ok, _ in DATA["frames"]):
                keyed(ob, "hide_render", 0, frames, hidden, "CONSTANT")
        out += obs
    return out


def clip_range(cam, objects):
    """Near and far planes spanning the scene from every camera position."""
    from mathutils import Vector

    pts = [ob.matrix_world @ Vector(c) for ob in objects for c in ob.bound_box]
    centres = [Vector(m[3::4][:3]) for _, ok, m in DATA["frames"] if ok]
    if not pts:
        return
    far = max((p - c).length for p in pts for c in centres[:: max(1, len(centres) // 50)])
    cam.data.clip_end = 2.0 * far
    cam.data.clip_start = max(far * 1e-4, 1e-4)


def world_from_ambient(scene, world_data):
    """The world's colour: environment radiance c + G @ w per channel over directions w (clipped at 0),
    from Texture Coordinate > Generated (a world shader's ray direction)."""
    world = bpy.data.worlds.new("occlusar_world")
    scene.world = world
    world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    background = nodes["Background"]
    background.inputs["Strength"].default_value = 1.0
    coord = nodes.new("ShaderNodeTexCoord")
    try:
        combine = nodes.new("ShaderNodeCombineColor")
    except RuntimeError:  # before Blender 3.3
        combine = nodes.new("ShaderNodeCombineRGB")
    for ch, (c, g) in enumerate(zip(world_data["constant"], world_data["gradient"])):
        dot = nodes.new("ShaderNodeVectorMath")
        dot.operation = "DOT_PRODUCT"
        dot.inputs[1].default_value = g
        links.new(coord.outputs["Generated"], dot.inputs[0])
        add = nodes.new("ShaderNodeMath")
        add.operation = "ADD"
        add.use_clamp = False
        add.inputs[1].default_value = c
        links.new(dot.outputs["Value"], add.inputs[0])
        clip = nodes.new("ShaderNodeMath")
        clip.operation = "MAXIMUM"
        clip.inputs[1].default_value = 0.0
        links.new(add.outputs["Value"], clip.inputs[0])
        links.new(clip.outputs["Value"], combine.inputs[ch])
    links.new(combine.outputs[0], background.inputs["Color"])
    return world


def lights(scene, col):
    """The estimated light (sun / point lamps and the world), else one default sun."""
    from mathutils import Vector

    data = DATA["light"]
    if data is None:
        light = bpy.data.objects.new("occlusar_sun", bpy.data.lights.new("occlusar_sun", "SUN"))
        col.objects.link(light)
        return [light]
    world_from_ambient(scene, data["world"])
    out = []
    for lamp in data["lamps"]:
        ld = bpy.data.lights.new(lamp["name"], lamp["type"])
        ld.energy = lamp["energy"]
        ld.color = lamp["colour"]
        if lamp["type"] == "SUN":
            ld.angle = lamp["angle"]
        else:
            ld.shadow_soft_size = lamp["radius"]
        ob = bpy.data.objects.new(lamp["name"], ld)
        ob.location = lamp["location"]
        ob.rotation_mode = "QUATERNION"
        ob.rotation_quaternion = Vector(lamp["direction"]).to_track_quat("Z", "Y")  # shines along its -z
        col.objects.link(ob)
        out.append(ob)
    return out


def main():
    scene = bpy.context.scene
    remove_startup_objects()
    col = collection()
    scene_settings(scene)
    cam = camera(scene, col)
    plate(scene, cam)
    mesh = scene_mesh(col)
    objects = virtual_objects(col)
    clip_range(cam, mesh + objects)
    lights(scene, col)
    if DATA["save_blend"]:
        bpy.ops.wm.save_as_mainfile(filepath=DATA["save_blend"])
    print("occlusar: scene built: %d frames, %d objects%s" % (len(DATA["frames"]), len(DATA["objects"]),
          ", saved " + DATA["save_blend"] if DATA["save_blend"] else ""))


main()
'''
