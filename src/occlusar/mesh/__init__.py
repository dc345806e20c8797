"""Scene meshing: the filtered depth maps fused into oriented points, screened Poisson, mesh filtering, colours
and export (stage `mesh`), then texture pages from the photos (stage `texture`)."""

from .stage import MeshConfig, MeshResult, run_mesh

__all__ = ["MeshConfig", "MeshResult", "run_mesh"]
