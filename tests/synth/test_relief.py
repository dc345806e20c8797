"""The generator's fine-relief option: relief within 0.5-3 cm of its base, the rest of the scene unchanged."""

import numpy as np

from occlusar.synth.relief import PANEL_DEPTH, TRUNK_RADIUS, TRUNK_XY, relief_parts
from occlusar.synth.scene import WALL_Y, build_scene, photo_path


def test_relief_objects_carry_centimetre_relief():
    parts = dict(relief_parts(WALL_Y))
    panel, trunk = parts["relief_panel"], parts["relief_trunk"]
    depth = WALL_Y - panel.vertices[:, 1]  # in front of the wall
    assert depth.min() > 0 and depth.max() <= PANEL_DEPTH + 2e-3
    assert np.percentile(depth, 90) - np.percentile(depth, 10) > 0.008  # relief, not a flat plate
    assert np.mean(panel.face_normals[:, 1]) < -0.9  # faces the cameras
    assert trunk.is_watertight and trunk.volume > 0
    side = trunk.vertices[(trunk.vertices[:, 2] > 0.05) & (trunk.vertices[:, 2] < 1.1)]
    r = np.linalg.norm(side[:, :2] - TRUNK_XY, axis=1)
    assert 0.01 < np.percentile(r, 95) - np.percentile(r, 5) < 0.06  # ridges and hollows
    assert abs(np.median(r) - TRUNK_RADIUS) < 0.02
    again = dict(relief_parts(WALL_Y))
    assert np.array_equal(again["relief_trunk"].vertices, trunk.vertices)  # seeded


def test_relief_leaves_the_rest_of_the_scene_unchanged():
    plain = build_scene(np.random.default_rng(3), texture_px=64)
    with_r = build_scene(np.random.default_rng(3), texture_px=64, relief=True)
    assert [m.name for m in with_r] == [m.name for m in plain] + ["relief_panel", "relief_trunk"]
    a, b = plain[2].mesh.visual.material.baseColorTexture, with_r[2].mesh.visual.material.baseColorTexture
    assert np.array_equal(np.asarray(a), np.asarray(b))
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    build_scene(r1, texture_px=64), build_scene(r2, texture_px=64, relief=True)
    assert np.allclose(photo_path(r1, 4)[0], photo_path(r2, 4)[0])
