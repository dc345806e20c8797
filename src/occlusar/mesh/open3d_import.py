"""`import open3d` without its visualization subpackage until something uses it.

`import open3d` (0.20) runs `import open3d.visualization`, whose `draw_plotly` imports dash and plotly: about
0.9 CPU-s of the mesh stage's start here, for a module the meshing never calls. `open3d()` puts a stand-in
under that name first; the first attribute asked of it (`o3d.visualization.draw_geometries`, say) imports the
real subpackage and answers from it, so nothing is lost to a caller that does use it.
"""

from __future__ import annotations

import importlib
import sys
import types

DEFERRED = "open3d.visualization"


class _Deferred(types.ModuleType):
    """Stands in for open3d.visualization; any attribute it lacks imports the real subpackage."""

    def __getattr__(self, name: str):
        if name == "__path__":  # a submodule import needs the real package
            return _real().__path__
        if name.startswith("__") and name.endswith("__"):
            raise AttributeError(name)  # probes of other module dunders (__file__, ...) import nothing
        return getattr(_real(), name)


def _real() -> types.ModuleType:
    """The real open3d.visualization, imported now if it was deferred."""
    mod = sys.modules.get(DEFERRED)
    if isinstance(mod, _Deferred):
        del sys.modules[DEFERRED]
        real = importlib.import_module(DEFERRED)  # sets open3d.visualization to it too
        mod.__dict__.update({k: v for k, v in vars(real).items() if not k.startswith("__")})
        return real
    return mod if mod is not None else importlib.import_module(DEFERRED)


def open3d() -> types.ModuleType:
    """The open3d package; imported here (when no one has yet) with open3d.visualization deferred."""
    mod = sys.modules.get("open3d")
    if mod is not None:
        return mod
    stand_in = _Deferred(DEFERRED)
    sys.modules[DEFERRED] = stand_in
    try:
        import open3d as o3d
    except BaseException:
        if sys.modules.get(DEFERRED) is stand_in:
            del sys.modules[DEFERRED]
        raise
    o3d.visualization = stand_in
    return o3d
