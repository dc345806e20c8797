"""Offscreen rendering (pyrender on Mesa EGL) and compositing with depth-only occluders."""
