"""Run inside Blender on a .blend the export saved with --shadow-catcher: one frame's shadow-catcher alpha.

    blender --background SCENE.blend --python blender_shadow_render.py -- OUT.png FRAME [SAMPLES]

Renders frame FRAME (1 = the video's first) with Cycles on a transparent film and no compositor (no
plate), denoising off (Debian's build has no OpenImageDenoiser): a pixel's alpha is the virtual objects'
coverage where they are seen and, on the shadow catcher (the scene mesh), how much of the light they take
away there. OUT.png: 16-bit RGBA.
"""

import sys

import bpy

args = sys.argv[sys.argv.index("--") + 1 :]
out, frame = args[0], int(args[1])
samples = int(args[2]) if len(args) > 2 else 32
scene = bpy.context.scene
scene.frame_set(frame)
scene.use_nodes = False
scene.render.engine = "CYCLES"
scene.render.film_transparent = True
scene.cycles.samples = samples
scene.cycles.use_denoising = False
scene.cycles.seed = 0
scene.render.resolution_percentage = 100
scene.view_settings.view_transform = "Standard"
scene.render.image_settings.file_format = "PNG"
scene.render.image_settings.color_mode = "RGBA"
scene.render.image_settings.color_depth = "16"
scene.render.filepath = out
bpy.ops.render.render(write_still=True)
