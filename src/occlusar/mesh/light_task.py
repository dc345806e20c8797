"""The light stage as one task of an executor's process (`Executor.beside`), beside the texture stage.

Here, not in the command's module, so that the worker that runs it imports only what the light stage needs
(not the CLI, click or the SfM modules).
"""

from __future__ import annotations

import time
from pathlib import Path


def light_task(root: str, force: bool):
    """The light stage of the workspace at `root` (its default config): (LightResult, wall s)."""
    from ..light.stage import LightConfig, run_light
    from ..workspace import Workspace
    from .open3d_import import open3d

    open3d()  # the ray caster's open3d, without its visualization subpackage (dash, plotly)
    t0 = time.perf_counter()
    return run_light(Workspace(Path(root)), LightConfig(), force=force), time.perf_counter() - t0
