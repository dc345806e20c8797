"""`warm_kernels` compiles every numba kernel the texture stage calls, with the stage's argument types: texturing
a scene after it compiles nothing more (else reconstruct's warm-up beside the mapper would miss the kernels
a first run pays for in the texture stage)."""

import numpy as np

from occlusar.mesh import raster
from occlusar.mesh.texture import TextureConfig, texture_mesh, warm_kernels

from .test_texture import scene_mesh, views_and_photos


def _signatures() -> dict:
    return {n: set(d.signatures) for n in dir(raster) if hasattr(d := getattr(raster, n), "signatures")}


def test_after_warm_kernels_the_texture_compiles_nothing_more():
    warm_kernels()
    before = _signatures()
    called = {n for n, s in before.items() if s}  # kernels called only from other kernels have no dispatch
    assert {"_zbuffer", "_face_tests", "_drop_outliers", "_potts_step", "_fill", "_grow"} <= called
    vertices, faces, _ = scene_mesh()
    views, photos = views_and_photos(gains=(0, 20, 0))  # levelling on
    tex = texture_mesh(vertices, faces, views, photos, TextureConfig(page_size=512), threads=2)
    assert np.all(tex.labels >= 0)
    assert _signatures() == before
