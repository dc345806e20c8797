"""numba's set-up without `scipy.linalg`'s import: part of `occlusar fuse`'s start.

At its first compile or cache load numba checks that a BLAS is there by importing `scipy.linalg.cython_blas`,
and Python imports the package `scipy.linalg` first: about 0.27 CPU s (all of scipy.linalg, scipy._lib's array
API layer, numpy.f2py), on the one core the start runs on, before the first frame. fuse's kernels use no
BLAS, and the check needs only the extension module itself (0.01 s). `preload_cython_blas` loads that module
from its file under its own name, so numba's import finds it in `sys.modules`. A later `import scipy.linalg`
still runs the package as usual; a finder bound to that import sets the package's `cython_blas` attribute,
which Python sets only for a submodule it loads itself.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
from pathlib import Path

NAME = "scipy.linalg.cython_blas"


def preload_cython_blas() -> bool:
    """Load `scipy.linalg.cython_blas` without its package, unless either is loaded already; True if loaded
    here. Anything unexpected (no scipy, another layout) leaves the normal import to numba."""
    if NAME in sys.modules or "scipy.linalg" in sys.modules:
        return False
    try:
        import scipy  # the top package alone: about 0.02 s

        folder = Path(scipy.__file__).parent / "linalg"
        path = next(
            (
                folder / f"cython_blas{s}"
                for s in importlib.machinery.EXTENSION_SUFFIXES
                if (folder / f"cython_blas{s}").is_file()
            ),
            None,
        )
        if path is None:
            return False
        spec = importlib.util.spec_from_file_location(NAME, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except Exception:  # the normal import then runs at numba's check, as before
        return False
    sys.modules[NAME] = module
    sys.meta_path.insert(0, _BindOnImport(module))
    return True


class _BindOnImport(importlib.abc.MetaPathFinder):
    """At the package's own import later, sets `scipy.linalg.cython_blas` to the preloaded module; one-shot."""

    def __init__(self, module):
        self.module = module

    def find_spec(self, name, path=None, target=None):
        if name != "scipy.linalg":
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None:
            return spec
        loader, module = spec.loader, self.module

        class _Loader(importlib.abc.Loader):
            def __getattr__(self, attr):  # the rest (resource readers, is_package, ...) is the real loader's
                return getattr(loader, attr)

            def create_module(self, spec):
                return loader.create_module(spec)

            def exec_module(self, pkg):
                pkg.cython_blas = module  # before the package's code runs, as a submodule import would leave it
                loader.exec_module(pkg)

        spec.loader = _Loader()
        return spec
