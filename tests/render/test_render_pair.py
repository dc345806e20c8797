"""The occluded and the plain patches of one pose drawn together (`render_occluded_and_plain`: the objects once,
the scene mask over them) equal the two renders from scratch, pixel for pixel."""

import numpy as np
import pytest

from occlusar.geometry import cam_from_world_looking_at
from occlusar.render.composite import OcclusionRenderer
from occlusar.view import gl
from occlusar.view.offscreen import Renderer
from tests.gl_scene import objects_and_real

W, H = 96, 72
K = np.array([[80.0, 0, 48.0], [0, 80.0, 36.0], [0, 0, 1]])
EYES = ([1.6, -1.4, 1.0], [-1.2, -1.5, 0.6], [0.2, 1.8, 1.4], [1.9, 0.3, 0.4], [0.1, -1.9, 0.5])


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return objects_and_real(tmp_path_factory.mktemp("objs"))


def _same(a, b):
    assert [p.roi for p in a] == [p.roi for p in b]
    for p, q in zip(a, b, strict=True):
        assert np.array_equal(p.rgb, q.rgb) and np.array_equal(p.alpha, q.alpha)
        assert (p.depth is None) == (q.depth is None)
        assert p.depth is None or np.array_equal(p.depth, q.depth)


@pytest.mark.parametrize("array_renderer", [True, False])
def test_the_pair_equals_the_two_renders_from_scratch(scene, array_renderer):
    objects, real = scene
    renderer = None if array_renderer else Renderer(W, H)
    occ = OcclusionRenderer(K, W, H, objects, real, renderer=renderer, chunk_faces=200, quantum=8)
    assert isinstance(occ.renderer, gl.ArrayRenderer) == array_renderer
    overs = []
    if array_renderer:  # the pair draws the scene over the objects' buffer: count those draws
        draw = occ.renderer._draw
        occ.renderer._draw = lambda *a, **k: overs.append(k.get("over", False)) or draw(*a, **k)
    try:
        hidden = 0
        for eye in EYES:
            cfw = cam_from_world_looking_at(eye, [0.0, 0.0, 0.2])
            occluded, plain = occ.render_occluded_and_plain(cfw)
            assert occ.latest[1] is plain and all(p.depth is not None for p in plain)
            _same(occluded, occ.render_occluded(cfw, depth=False))
            _same(plain, occ.render_occluded(cfw, occlusion=False))
            hidden += sum(int(np.count_nonzero(q.alpha > p.alpha)) for p, q in zip(occluded, plain, strict=True))
        assert hidden > 100  # the scene hides part of the objects somewhere
        if array_renderer:
            assert sum(overs) >= len(EYES)
    finally:
        occ.close()
        if renderer is not None:
            renderer.close()


def test_the_pair_without_depth_reads_the_same_colours_and_no_depth(scene):
    objects, real = scene
    occ = OcclusionRenderer(K, W, H, objects, real, chunk_faces=200, quantum=8)
    try:
        cfw = cam_from_world_looking_at(EYES[0], [0.0, 0.0, 0.2])
        occluded, plain = occ.render_occluded_and_plain(cfw, depth=False)
        assert plain and all(p.depth is None for p in plain) and occ.latest[1] is plain
        occluded_z, plain_z = occ.render_occluded_and_plain(cfw)
        _same(occluded, occluded_z)
        for p, q in zip(plain, plain_z, strict=True):
            assert np.array_equal(p.rgb, q.rgb) and np.array_equal(p.alpha, q.alpha) and q.depth is not None
    finally:
        occ.close()
