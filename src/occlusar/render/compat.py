"""Make pyrender 0.1.45 usable here: EGL platform and NumPy 2.

pyrender 0.1.45 (the last release) calls `np.infty` in `Mesh.bounds`; NumPy 2 removed that alias, so
any code path that asks a pyrender mesh for its bounds (scene bounds, centroid, `Scene.scale`) raises
AttributeError. The fix chosen: restore the alias `np.infty = np.inf` before pyrender is imported
(a plain alias of the same float, nothing else changes). `import_pyrender()` is the only way occlusar
imports pyrender; tests/render/test_compat.py asserts that `Mesh.bounds` works.
"""

from __future__ import annotations

import os


def import_pyrender():
    """Import pyrender with the EGL platform selected and the NumPy 2 alias restored."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import numpy as np

    if not hasattr(np, "infty"):
        np.infty = np.inf  # removed in NumPy 2; pyrender 0.1.45 Mesh.bounds still uses it
    import pyrender

    return pyrender
