"""The scene's light: estimated from the photos and the mesh (the `light` reconstruct stage), used to shade
the virtual objects and to cast their shadows on the real scene (`model` holds the light and its file)."""
