"""The synthetic room variant (fuse's hard case): most depths lie beyond fuse's default --max-depth."""

import numpy as np

from occlusar.geometry import invert
from occlusar.synth.scene import ROOM_VIDEO_RADIUS, build_scene, scene_geometry, video_path
from occlusar.view.raycast import MeshCaster


def test_room_variant_is_closed_and_deeper_than_the_default_max_depth_with_the_same_objects():
    room = build_scene(np.random.default_rng(0), texture_px=64, room=True)
    open_ = build_scene(np.random.default_rng(0), texture_px=64)
    names = [m.name for m in room]
    assert {"wall_left", "wall_right", "wall_behind", "ceiling"} <= set(names)
    # the objects keep their textures (the seeded generator draws them in the same order)
    for a, b in zip(room, open_):
        assert a.name == b.name
        assert np.array_equal(
            np.asarray(a.mesh.visual.material.baseColorTexture), np.asarray(b.mesh.visual.material.baseColorTexture)
        )
    g = scene_geometry(room)
    caster = MeshCaster(g.vertices, g.faces)
    K = np.array([[0.78 * 720, 0, 360.0], [0, 0.78 * 720, 270.0], [0, 0, 1]])
    Ks = K.copy()
    Ks[:2] *= 0.25  # the 720x540 video camera at 180x135
    depths = []
    for world_from_cam in video_path(5, radius=ROOM_VIDEO_RADIUS, height=1.3):
        depths.append(caster.depth_image(Ks, invert(world_from_cam), 180, 135))
    d = np.concatenate([x.ravel() for x in depths])
    assert (d > 0).all()  # a closed room: every ray hits a wall
    assert np.percentile(d, 2) > 1.2 and np.percentile(d, 98) > 6.0
    assert 0.3 < (d > 4.0).mean() < 0.7  # about half of every frame lies beyond fuse's default 4 m
