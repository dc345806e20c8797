"""Pipelines that combine several subpackages into one command's work (e.g. composite = tracking + rendering).

The subpackages below stay independent of each other (`render/` knows no tracker, `track/` no renderer);
the choices between them (a poses file or the tracker, a video or an RGB-D folder) are made here.
"""
