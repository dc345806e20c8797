"""Make pyrender 0.1.45 usable here: EGL platform, NumPy 2, transparent materials over transparent black, draw order.

pyrender 0.1.45 (the last release) calls `np.infty` in `Mesh.bounds`; NumPy 2 removed that alias, so
any code path that asks a pyrender mesh for its bounds (scene bounds, centroid, `Scene.scale`) raises
AttributeError. The fix chosen: restore the alias `np.infty = np.inf` before pyrender is imported
(a plain alias of the same float, nothing else changes).

pyrender blends "BLEND" materials with glBlendFunc(SRC_ALPHA, ONE_MINUS_SRC_ALPHA), which applies to the
alpha channel too: a material of alpha a drawn over transparent black leaves alpha a^2, so a 50 %
transparent virtual object came out at 25 % coverage (too faint in the composite, absent from the masks).
The fix: pyrender's renderer module gets a glBlendFunc that keeps that colour blend and accumulates alpha
as "over" (ONE, ONE_MINUS_SRC_ALPHA), leaving alpha a. Opaque output and RGB renders are unchanged.

pyrender keeps a scene's mesh nodes in a `set` and draws the opaque ones sorted by their pose's distance
from the camera; meshes with equal poses (every scene part sits at the identity) were drawn in set order,
which follows the nodes' memory addresses and so changes from run to run. Where two surfaces meet at equal
depth (a box on the floor) the first drawn wins the depth test, so two renders of one scene differed at
contact pixels by tens of grey levels. The fix: the scene's mesh nodes are an insertion-ordered set, so
equal-distance meshes are drawn in the order they were added (pyrender's sort is stable).

`import_pyrender()` is the only way occlusar imports pyrender; tests/view/test_compat.py covers all three.
"""

from __future__ import annotations

import os
from collections.abc import MutableSet


class InsertionOrderedSet(MutableSet):
    """A set that iterates in insertion order (pyrender's scene mesh-node set: a deterministic draw order)."""

    def __init__(self, items=()):
        self._items = dict.fromkeys(items)

    def __contains__(self, item) -> bool:
        return item in self._items

    def __iter__(self):
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def add(self, item) -> None:
        self._items[item] = None

    def discard(self, item) -> None:
        self._items.pop(item, None)


def _ordered_mesh_nodes(scene_cls) -> None:
    """Make `scene_cls` (pyrender.Scene) keep its mesh nodes in insertion order, also after `clear()`."""
    init, clear = scene_cls.__init__, scene_cls.clear

    def ordered_init(self, *args, **kwargs):
        init(self, *args, **kwargs)
        self._mesh_nodes = InsertionOrderedSet(self._mesh_nodes)

    def ordered_clear(self):
        clear(self)
        self._mesh_nodes = InsertionOrderedSet()

    scene_cls.__init__, scene_cls.clear = ordered_init, ordered_clear
    scene_cls._occlusar_ordered = True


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
    if not getattr(pyrender.Scene, "_occlusar_ordered", False):
        _ordered_mesh_nodes(pyrender.Scene)
    return pyrender
