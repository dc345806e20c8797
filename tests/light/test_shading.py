"""The compositor's lit shader against the numpy light model: a matte quad under ambient SH plus a key."""

import numpy as np
import pytest

from occlusar.geometry import cam_from_world_looking_at
from occlusar.light.model import KeyLight, SceneLight, shade, to_linear, to_srgb8
from occlusar.light.sh import gradient_sh
from occlusar.light.shading import ShaderLight


@pytest.mark.parametrize("kind", ["directional", "point"])
def test_lit_quad_matches_the_light_model(kind, tmp_path):
    from occlusar.render.virtual import load_virtual
    from occlusar.view.offscreen import Renderer

    base = np.array([0.6, 0.45, 0.3])
    (tmp_path / "q.mtl").write_text("newmtl m\nKd 0.6 0.45 0.3\n")
    (tmp_path / "q.obj").write_text(
        "mtllib q.mtl\nv -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nvn 0 0 1\nusemtl m\nf 1//1 2//1 3//1\nf 1//1 3//1 4//1\n"
    )
    quad = load_virtual(tmp_path / "q.obj").scene
    d = np.array([0.3, -0.2, 0.93])
    d /= np.linalg.norm(d)
    key = (
        KeyLight("directional", tuple(d), (1.0, 0.9, 0.8), 0.7)
        if kind == "directional"
        else KeyLight("point", tuple(d), (1.0, 0.9, 0.8), 0.7, tuple(2.0 * d), 2.0)
    )
    light = SceneLight(gradient_sh([0.1] * 3, [0.3] * 3), (key,))
    K = np.array([[200.0, 0, 32], [0, 200.0, 32], [0, 0, 1]])
    cfw = cam_from_world_looking_at(np.array([0.0, -0.01, 3.0]), np.zeros(3), up=(0, 1, 0))
    with Renderer(64, 64) as r:
        r.add_mesh("quad", quad)
        rgba, depth = r.render_rgba(K, cfw, 64, 64, lambert=ShaderLight(light, specular=(0.0, 1.0)))
    assert depth[32, 32] > 0
    # expected at the image centre: the point of the quad the optical axis meets (about the origin)
    expect = to_srgb8(shade(to_linear(np.round(base * 255))[None], np.array([[0, 0, 1.0]]), np.zeros((1, 3)), light))
    assert np.abs(rgba[32, 32, :3].astype(int) - expect[0].astype(int)).max() <= 3
