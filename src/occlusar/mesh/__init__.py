"""Scene meshing: the filtered depth maps fused into oriented points, screened Poisson, mesh filtering, colours
and export (stage `mesh`), then texture pages from the photos (stage `texture`).

The stage's names are read from `mesh.stage` on first use: it imports numba (through `dense.filtering`), about a
second of start-up that a command using only `mesh.filtering` (the composite's occluder) need not pay."""

__all__ = ["MeshConfig", "MeshResult", "run_mesh"]


def __getattr__(name: str):
    if name in __all__:
        from . import stage

        return getattr(stage, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
