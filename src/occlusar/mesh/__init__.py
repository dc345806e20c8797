"""Scene meshing: TSDF fusion of filtered depth maps, mesh filtering, colours and export (stage `mesh`)."""

from .stage import MeshConfig, MeshResult, run_mesh

__all__ = ["MeshConfig", "MeshResult", "run_mesh"]
