"""The light stage's fallback without photos: the light from the mesh's vertex colours, with a warning."""

import logging

import numpy as np
import pytest
import trimesh

from occlusar.errors import StageFailed
from occlusar.light.model import KeyLight, SceneLight, shade, to_srgb8
from occlusar.light.sh import constant_sh
from occlusar.light.stage import LightConfig, light_from_vertex_colours
from occlusar.light.visibility import ShadowRays

SUN = np.array([0.5, -0.4, 0.77]) / np.linalg.norm([0.5, -0.4, 0.77])


def _floor_and_boxes() -> trimesh.Trimesh:
    """A 4 x 4 m floor of 0.04 m cells and two boxes standing on it, finely subdivided (vertices dense
    enough to carry the shadows' edges)."""
    n = 100
    x, y = np.meshgrid(np.linspace(-2, 2, n + 1), np.linspace(-2, 2, n + 1))
    v = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]
    i = np.arange(n * (n + 1)).reshape(n, n + 1)[:, :n].ravel()
    f = np.r_[np.c_[i, i + 1, i + n + 2], np.c_[i, i + n + 2, i + n + 1]]
    parts = [trimesh.Trimesh(v, f, process=False)]
    for size, at in (((0.5, 0.5, 0.6), (-0.6, 0.3, 0.3)), ((0.4, 0.6, 0.9), (0.7, -0.2, 0.45))):
        b = trimesh.creation.box(size)
        b.apply_translation(at)
        for _ in range(4):
            b = b.subdivide()
        parts.append(b)
    return trimesh.util.concatenate(parts)


def test_a_sun_is_found_from_the_vertex_colours_with_a_warning(caplog):
    mesh = _floor_and_boxes()
    rng = np.random.default_rng(0)
    albedo = np.clip(rng.lognormal(np.log(0.3), 0.2, (len(mesh.vertices), 1)) * np.ones(3), 0, 1)
    light = SceneLight(constant_sh([0.25] * 3), (KeyLight("directional", tuple(SUN), intensity=0.8),))
    n = np.asarray(mesh.vertex_normals)
    vis = ShadowRays(mesh.vertices, mesh.faces).hard_visibility(mesh.vertices, n, list(light.keys), offset=4e-3).T
    colours = to_srgb8(shade(albedo, n, np.asarray(mesh.vertices), light, vis.astype(float)))
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.c_[colours, np.full(len(colours), 255)])
    with caplog.at_level(logging.WARNING):
        est = light_from_vertex_colours(mesh, LightConfig(per_view=2000, max_views=10))
    assert any("vertex colours" in r.getMessage() for r in caplog.records)
    assert est.stats["key_claimed"] and est.stats["source"] == "vertex colours", est.stats
    assert np.degrees(np.arccos(np.clip(np.dot(est.keys[0].direction, SUN), -1, 1))) < 5.0


def test_no_photos_and_no_vertex_colours_is_one_line():
    mesh = trimesh.creation.box((1, 1, 1))
    with pytest.raises(StageFailed, match="undistorted photos .* or a mesh with vertex colours"):
        light_from_vertex_colours(mesh)
