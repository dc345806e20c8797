"""Dense reconstruction on the CPU: undistortion, per-view depth maps, depth filtering, previews.

Stages (each `run_<stage>(ws, cfg)` follows the Workspace skip/resume protocol):
`run_undistort` -> `run_depth` (one `estimate_view_depth` task per view) -> `run_depth_filter`.
"""

from .config import DenseConfig, dense_config_for_quality

__all__ = ["DenseConfig", "dense_config_for_quality"]
