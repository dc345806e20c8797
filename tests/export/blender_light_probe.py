"""Run inside Blender on a .blend the export saved: the radiance a white diffuse plane shows under its light.

    blender --background SCENE.blend --python blender_light_probe.py -- OUT.json X,Y,Z NX,NY,NZ [...]

For each point and normal given (scene frame), a 0.05 m white diffuse plane there facing that normal is
rendered alone by Cycles (the scene's meshes and the plate hidden, so only the world and the lamps light
it) from 1 m along its normal; OUT.json gets [[r, g, b], ...], the linear radiance at the image centre.
"""

import json
import os
import sys

import bpy
from mathutils import Vector

args = sys.argv[sys.argv.index("--") + 1 :]
out = args[0]
probes = [
    (Vector(map(float, p.split(","))), Vector(map(float, n.split(","))).normalized())
    for p, n in zip(args[1::2], args[2::2])
]
scene = bpy.context.scene
for ob in bpy.data.objects:
    if ob.type == "MESH":
        if ob.animation_data is not None:  # the objects' visibility is keyed where frames have no pose
            ob.animation_data.action = None
        ob.hide_render = True
scene.use_nodes = False
scene.render.film_transparent = False
scene.render.engine = "CYCLES"
scene.cycles.samples = 64
scene.cycles.use_denoising = False
scene.cycles.max_bounces = 0  # direct light only: the world and the lamps, as light.json's model has it
scene.render.resolution_x = scene.render.resolution_y = 16
scene.render.resolution_percentage = 100
scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1
scene.view_settings.view_transform = "Standard"
scene.render.image_settings.file_format = "OPEN_EXR"
mat = bpy.data.materials.new("probe_white")
mat.use_nodes = True
nodes = mat.node_tree.nodes
for n in list(nodes):
    if n.type != "OUTPUT_MATERIAL":
        nodes.remove(n)
diffuse = nodes.new("ShaderNodeBsdfDiffuse")
diffuse.inputs["Color"].default_value = (1, 1, 1, 1)
mat.node_tree.links.new(diffuse.outputs[0], nodes["Material Output"].inputs[0])
cam = bpy.data.objects.new("probe_camera", bpy.data.cameras.new("probe_camera"))
scene.collection.objects.link(cam)
cam.data.lens = 200.0
scene.camera = cam
result = []
for i, (p, n) in enumerate(probes):
    bpy.ops.mesh.primitive_plane_add(size=0.05, location=p)
    plane = bpy.context.active_object
    plane.rotation_mode = "QUATERNION"
    plane.rotation_quaternion = n.to_track_quat("Z", "Y")
    plane.data.materials.append(mat)
    plane.visible_shadow = False
    cam.location = p + n * 1.0
    cam.rotation_mode = "QUATERNION"
    cam.rotation_quaternion = n.to_track_quat("Z", "Y")  # a camera looks along its -z: at the plane
    scene.render.filepath = os.path.join(os.path.dirname(out), f"probe_{i}.exr")
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(scene.render.filepath)
    px = list(img.pixels[:])
    w, h = img.size
    rgb = [0.0, 0.0, 0.0]
    for y in (h // 2 - 1, h // 2):
        for x in (w // 2 - 1, w // 2):
            k = (y * w + x) * 4
            rgb = [rgb[c] + px[k + c] / 4 for c in range(3)]
    result.append(rgb)
    bpy.data.objects.remove(plane, do_unlink=True)
with open(out, "w") as fh:
    json.dump(result, fh)
