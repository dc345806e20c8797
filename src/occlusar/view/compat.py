"""Make pyrender 0.1.45 usable here: EGL platform, NumPy 2, and transparent materials over transparent black.

pyrender 0.1.45 (the last release) calls `np.infty` in `Mesh.bounds`; NumPy 2 removed that alias, so
any code path that asks a pyrender mesh for its bounds (scene bounds, centroid, `Scene.scale`) raises
AttributeError. The fix chosen: restore the alias `np.infty = np.inf` before pyrender is imported
(a plain alias of the same float, nothing else changes).

pyrender blends "BLEND" materials with glBlendFunc(SRC_ALPHA, ONE_MINUS_SRC_ALPHA), which applies to the
alpha channel too: a material of alpha a drawn over transparent black leaves alpha a^2, so a 50 %
transparent virtual object came out at 25 % coverage (too faint in the composite, absent from the masks).
The fix: pyrender's renderer module gets a glBlendFunc that keeps that colour blend and accumulates alpha
as "over" (ONE, ONE_MINUS_SRC_ALPHA), leaving alpha a. Opaque output and RGB renders are unchanged.

`import_pyrender()` is the only way occlusar imports pyrender; tests/view/test_compat.py covers both.
"""

from __future__ import annotations

import os


def import_pyrender():
    """Import pyrender with the EGL platform selected, the NumPy 2 alias restored and alpha blending fixed."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import numpy as np

    if not hasattr(np, "infty"):
        np.infty = np.inf  # removed in NumPy 2; pyrender 0.1.45 Mesh.bounds still uses it
    import pyrender
    import pyrender.renderer as renderer_module

    if not getattr(renderer_module, "_occlusar_blend", False):
        from OpenGL import GL

        def blend_func(src, dst):
            if src == GL.GL_SRC_ALPHA and dst == GL.GL_ONE_MINUS_SRC_ALPHA:
                GL.glBlendFuncSeparate(GL.GL_SRC_ALPHA, GL.GL_ONE_MINUS_SRC_ALPHA, GL.GL_ONE, GL.GL_ONE_MINUS_SRC_ALPHA)
            else:
                GL.glBlendFunc(src, dst)

        renderer_module.glBlendFunc = blend_func  # pyrender/renderer.py calls it by this module-level name
        renderer_module._occlusar_blend = True
    return pyrender
