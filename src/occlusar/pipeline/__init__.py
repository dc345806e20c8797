"""Pipelines that combine several subpackages into one command's work: the dense half of `reconstruct`
(dense depth, then the mesh and texture stages). The composite has its own package, `occlusar.composite`.
"""
