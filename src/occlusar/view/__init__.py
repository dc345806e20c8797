"""How the scene looks from a camera: offscreen renders and ray casts of triangle meshes.

`offscreen.Renderer` draws colour and metric depth with pyrender (the generator's photos, the compositor's
layers, tracking maps rendered from a mesh); `raycast.MeshCaster` casts rays onto a mesh with Open3D's BVH
(exact depth at pixel centres, hits and normals of chosen pixels, visibility, distances to the surface).
Arrays in, arrays out: no workspace, no tracking, no reconstruction. track/, synth/, bench/, render/ and the
metrics use it; it imports none of them.
"""
