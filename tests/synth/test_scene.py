"""Scene content: texture variants, virtual objects placement, camera paths, the synth CLI's errors."""

import numpy as np

from occlusar.geometry import world_from_cam_looking_at
from occlusar.synth.noise import KinectNoise, corrupt_depth
from occlusar.synth.scene import build_scene, build_virtual, furniture_parts, noise_texture, photo_path, video_path


def test_texture_variants():
    rng = np.random.default_rng(0)
    rich = noise_texture(rng, 256, "rich").astype(float)
    low = noise_texture(rng, 256, "low").astype(float)
    rep = noise_texture(rng, 256, "repeated")
    # rich: strong fine detail (gradients); low: nearly flat
    grad = lambda im: np.abs(np.diff(im.mean(2), axis=1)).mean()
    assert grad(rich) > 10 * grad(low) and low.std(axis=(0, 1)).max() < 8
    # repeated: 8x8 copies of one 32 px tile; rich: no such period
    assert np.array_equal(rep[:32, :32], rep[32:64, 96:128])
    assert np.abs(rich[:32, :32] - rich[32:64, 96:128]).mean() > 10


def test_look_at_is_opencv_axes():
    T = world_from_cam_looking_at(np.array([0.0, -3.0, 1.0]), np.array([0.0, 0.0, 1.0]))
    assert np.allclose(T[:3, 2], [0, 1, 0])  # z forward
    assert np.allclose(T[:3, 0], [1, 0, 0])  # x right
    assert np.allclose(T[:3, 1], [0, 0, -1])  # y down (world z is up)
    assert np.isclose(np.linalg.det(T[:3, :3]), 1.0)


def test_paths_are_smooth_and_distinct():
    photos = photo_path(np.random.default_rng(0), 24)
    video = video_path(90)
    assert len(photos) == 24 and len(video) == 90
    c = np.array([T[:3, 3] for T in video])
    step = np.linalg.norm(np.diff(c, axis=0), axis=1)
    assert step.max() < 0.06  # < 1.8 m/s at 30 fps
    assert np.abs(np.diff(step)).max() < 0.002  # no jumps: speed changes smoothly
    heights = sorted({round(T[2, 3], 1) for T in photos})
    assert min(heights) < 1.0 and max(heights) > 1.6


def test_furniture_is_thin_closed_and_leaves_the_rest_unchanged():
    parts = dict(furniture_parts())
    assert {"shelf_board_0", "table_top", "table_leg_0", "chair_leg_3", "chair_seat"} <= set(parts)
    for name, m in parts.items():
        assert m.is_watertight and m.bounds[0, 2] >= -1e-9  # closed boards standing on the floor
        assert np.sort(m.extents)[0] <= 0.04 + 1e-9, name  # every piece is thin in some direction
        assert m.bounds[1, 1] < 1.5  # in front of the back wall
    plain = build_scene(np.random.default_rng(3), texture_px=64)
    with_f = build_scene(np.random.default_rng(3), texture_px=64, furniture=True)
    assert [m.name for m in with_f[: len(plain)]] == [m.name for m in plain]
    a, b = plain[2].mesh.visual.material.baseColorTexture, with_f[2].mesh.visual.material.baseColorTexture
    assert np.array_equal(np.asarray(a), np.asarray(b))  # same textures: same photos of the rest
    # the photo path drawn after the scene is the same too
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    build_scene(r1, texture_px=64), build_scene(r2, texture_px=64, furniture=True)
    assert np.allclose(photo_path(r1, 4)[0], photo_path(r2, 4)[0])


def test_virtual_objects_sit_on_the_floor():
    v = build_virtual()
    assert set(v) == {"object_behind", "object_front"}
    for m in v.values():
        assert abs(m.bounds[0, 2]) < 1e-6


def test_kinect_noise_grows_with_depth():
    rng = np.random.default_rng(0)
    near, far = np.full((200, 200), 1.0, np.float32), np.full((200, 200), 3.5, np.float32)
    en = np.abs(corrupt_depth(near, rng) - 1.0)
    ef = np.abs(corrupt_depth(far, rng) - 3.5)
    en, ef = en[en < 1], ef[ef < 1]  # drop the holes
    assert np.median(ef) > 3 * np.median(en)
    d = np.full((100, 100), 2.0, np.float32)
    d[:, 50:] = 3.0  # a depth edge: holes along it
    out = corrupt_depth(d, rng, KinectNoise(dropout=0.0))
    assert (out[:, 47:53] == 0).mean() > 0.5 and (out[:, :40] == 0).mean() < 0.01


def test_synth_cli_bad_size_is_one_line(cli):
    p = cli.process("synth", "/tmp/never", "--photo-size", "big")
    assert p.returncode != 0 and "Traceback" not in p.stderr and "WxH" in p.stderr
