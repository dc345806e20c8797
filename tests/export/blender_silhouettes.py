"""Run inside Blender after an exported scene.py: render silhouettes of chosen frames with Workbench.

    blender --background --factory-startup --python scene.py --python blender_silhouettes.py -- OUT F1 F2 ...

Writes OUT/plate_FFFF.png (the export's own compositing, every mesh hidden: the movie clip's frame),
OUT/virtual_FFFF.png (the virtual objects alone, their animated visibility kept) and
OUT/mesh_FFFF.png (the scene mesh alone), RGBA, one sample per pixel at its centre (anti-aliasing off), and
OUT/cameras.json: the camera's matrix_world per frame (what Blender evaluated).
"""

import json
import os
import sys

import bpy

args = sys.argv[sys.argv.index("--") + 1 :]
out, frames = args[0], [int(f) for f in args[1:]]
scene = bpy.context.scene
scene.render.engine = "BLENDER_WORKBENCH"
scene.render.image_settings.file_format = "PNG"
meshes = [ob for ob in bpy.data.objects if ob.type == "MESH"]
hidden = [ob.hide_render for ob in meshes]
for ob in meshes:
    ob.hide_render = True
for f in frames:
    scene.frame_set(f)
    scene.render.filepath = os.path.join(out, f"plate_{f:04d}.png")
    bpy.ops.render.render(write_still=True)
for ob, h in zip(meshes, hidden):
    ob.hide_render = h
scene.use_nodes = False  # the plate compositing of the export: not part of a silhouette
scene.render.film_transparent = True
scene.display.render_aa = "OFF"  # Workbench's 8-sample pattern is not centred on the pixel (0.1 px off)
scene.display.shading.light = "FLAT"
scene.display.shading.color_type = "SINGLE"
scene.display.shading.single_color = (1.0, 1.0, 1.0)
scene.view_settings.view_transform = "Standard"
scene.render.image_settings.file_format = "PNG"
scene.render.image_settings.color_mode = "RGBA"
mesh = [ob for ob in bpy.data.objects if ob.name.startswith("occlusar_scene_mesh")]
virtual = [ob for ob in bpy.data.objects if "occlusar_virtual" in ob.keys()]
for ob in mesh:
    ob.is_holdout = False
cameras = {}


def render(name, frame):
    scene.frame_set(frame)
    cameras[frame] = [list(r) for r in scene.camera.matrix_world]
    scene.render.filepath = os.path.join(out, f"{name}_{frame:04d}.png")
    bpy.ops.render.render(write_still=True)


for ob in mesh:
    ob.hide_render = True
for f in frames:
    render("virtual", f)
for ob in mesh:
    ob.hide_render = False
for ob in virtual:
    if ob.animation_data is not None:
        ob.animation_data.action = None
    ob.hide_render = True
for f in frames:
    render("mesh", f)
with open(os.path.join(out, "cameras.json"), "w") as fh:
    json.dump(
        {
            "frames": cameras,
            "lens": scene.camera.data.lens,
            "shift": [scene.camera.data.shift_x, scene.camera.data.shift_y],
        },
        fh,
    )
