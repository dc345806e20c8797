"""Work reconstruct starts beside COLMAP's mapper, on the core it leaves idle: the dense stages' imports and
the texture's kernels in this process (`BesideMapping`), the light estimate's imports in the pool's workers
(`light_worker_imports`). Importing this module loads none of them."""

from __future__ import annotations

import logging
import threading

log = logging.getLogger(__name__)


class BesideMapping:
    """Work for the core COLMAP's mapper leaves idle (it releases the GIL and, on so few photos, runs on one
    core), on a thread started as mapping begins: the dense stages' modules (pipeline/dense.py: numba, SciPy's
    sparse graphs, the mesh and texture stages; about 0.6 CPU-s that reconstruct's start-up no longer pays) and
    the libraries the mesh, texture and light stages load on first use (Open3D, trimesh, SciPy's KD-tree,
    sparse solver and image filters: about 1 CPU-s), then, when the texture stage is to run, its numba kernels (`mesh.texture.warm_kernels`: about
    0.9 CPU-s from numba's cache, about 12 CPU-s to compile on a first run).

    `wait_imports()` before `run_dense`; `join()` after it. A kernel still compiling when the texture stage
    calls it makes that call wait for it (numba compiles under one lock), never compile twice. Not a daemon
    thread: a command that fails after mapping began exits when it is done (a daemon thread inside LLVM or
    an extension's import at interpreter exit can crash the exit)."""

    def __init__(self, texture: bool = True):
        self._imported = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(texture,), name="beside-mapping")
        self._thread.start()

    def _run(self, texture: bool) -> None:
        try:
            import scipy.ndimage  # noqa: F401
            import scipy.sparse.linalg  # noqa: F401
            import scipy.spatial  # noqa: F401
            import trimesh  # noqa: F401

            from ..mesh.open3d_import import open3d
            from . import dense  # noqa: F401 - the stages' modules, before the command's thread needs them

            open3d()
        except Exception as e:  # noqa: BLE001 - the stage that needs it imports it again and reports it
            log.debug("importing the dense stages' libraries beside mapping failed: %s", e)
        finally:
            self._imported.set()
        if texture:
            try:
                from ..mesh.texture import warm_kernels

                log.debug("texture kernels ready beside mapping in %.1f s", warm_kernels())
            except Exception as e:  # noqa: BLE001 - the texture stage compiles them itself and reports errors
                log.debug("compiling the texture kernels beside mapping failed: %s", e)

    def wait_imports(self) -> None:
        self._imported.wait()

    def join(self) -> None:
        self._thread.join()


def light_worker_imports() -> None:
    """Import in a pool worker what the light's estimate (`light.stage.workspace_light_task`) loads on first use:
    Open3D without its visualization, trimesh, pycolmap (about 1.2 CPU-s). reconstruct starts it on each worker
    as mapping begins (`Executor.beside`, never waited for), when the pool is idle and COLMAP's mapper leaves a
    core free, so that the estimate, which runs beside the texture stage and finishes after it, starts
    computing at once. (Started as the mesh stage began, it slowed that stage's own one-core work by about
    0.9 s.)"""
    import pycolmap  # noqa: F401
    import trimesh  # noqa: F401

    from ..mesh.open3d_import import open3d

    open3d()
