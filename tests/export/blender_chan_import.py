"""Run inside Blender: import a .chan file with Blender's own Nuke add-on (io_anim_nuke_chan) onto a new camera.

    blender --background --factory-startup --python blender_chan_import.py -- CHAN OUT.json SENSOR_W SENSOR_H

The add-on reads the rotations in order ZXY (Nuke's default) and turns Nuke's y-up world to Blender's z-up
("Make Z up"); OUT.json gets the camera's matrix_world and lens per frame of the file.
"""

import json
import sys

import addon_utils
import bpy

chan, out, sw, sh = sys.argv[sys.argv.index("--") + 1 :]
addon_utils.enable("io_anim_nuke_chan", default_set=True)
cam = bpy.data.objects.new("chan_camera", bpy.data.cameras.new("chan_camera"))
bpy.context.scene.collection.objects.link(cam)
bpy.context.view_layer.objects.active = cam
bpy.ops.import_scene.import_chan(
    filepath=chan, rotation_order="ZXY", z_up=True, sensor_width=float(sw), sensor_height=float(sh)
)
frames = sorted({int(k.co[0]) for fc in cam.animation_data.action.fcurves for k in fc.keyframe_points})
res = {}
for f in frames:
    bpy.context.scene.frame_set(f)
    res[f] = {"matrix_world": [list(r) for r in cam.matrix_world], "lens": cam.data.lens}
with open(out, "w") as fh:
    json.dump(res, fh)
