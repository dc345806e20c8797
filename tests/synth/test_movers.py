"""Movers in the generator: reproducible walks, in the video and its truth only; the exposure drift's bounds."""

import json

import cv2
import numpy as np
import pytest

from occlusar.synth import SynthConfig, generate_scene
from occlusar.synth.movers import apply_gain, build_movers, exposure_gains, mover_triangles


def test_movers_are_reproducible_and_walk_in_their_window():
    a, b = build_movers(5, 3), build_movers(5, 3)
    assert [m.start for m in a] == [m.start for m in b] and [m.t0 for m in a] == [m.t0 for m in b]
    assert np.array_equal(np.asarray(a[0].mesh.vertices), np.asarray(b[0].mesh.vertices))
    m = a[0]
    assert m.world_from_mover(m.t0 - 1e-3) is None and m.world_from_mover(m.t1 + 1e-3) is None
    assert np.allclose(m.world_from_mover(m.t0)[:2, 3], m.start) and np.allclose(m.world_from_mover(m.t1)[:2, 3], m.end)
    lo, hi = m.mesh.bounds
    assert abs(lo[2]) < 1e-9 and 1.5 < hi[2] < 1.9  # stands on the floor, person-sized
    assert a[0].start[1] < -1.0 < -0.6 < a[1].start[1]  # even ones nearer the camera than the front object
    assert mover_triangles(a, -1.0) is None


def test_exposure_gains_stay_within_the_amplitude_and_reach_it():
    g = exposure_gains(0, 90, 0.3)
    assert g.shape == (90, 3) and np.all(np.abs(g - 1) <= 0.3 + 1e-9) and np.abs(g - 1).max() > 0.2
    assert np.array_equal(exposure_gains(0, 5, 0.0), np.ones((5, 3)))
    assert apply_gain(np.full((2, 2, 3), 200, np.uint8), np.array([1.5, 1.0, 0.5]))[0, 0].tolist() == [255, 200, 100]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    cfg = SynthConfig(
        seed=0,
        n_photos=2,
        photo_width=160,
        photo_height=120,
        n_frames=12,
        video_width=160,
        video_height=120,
        texture_px=128,
        rgbd=False,
        movers=2,
    )
    return generate_scene(tmp_path_factory.mktemp("movers"), cfg)


def test_a_mover_hides_the_virtual_objects_in_the_truth(scene):
    root = scene.root
    rows = json.loads((root / "truth" / "movers.json").read_text())["frames"]
    assert len(rows) == 12 and scene.stats["frames_mover_in_front"] > 0
    i = max(range(12), key=lambda k: rows[k]["hidden_virtual_px"])
    movers = cv2.imread(str(root / "truth" / "mover_masks" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
    truth = cv2.imread(str(root / "truth" / "masks" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
    assert (movers == 255).sum() == rows[i]["hidden_virtual_px"] > 0
    assert not np.any((movers == 255) & (truth > 0))  # where a mover is nearer, the virtual pixel is hidden
    # the video shows the mover where the mask says, the first frame (before any walk) has none
    assert rows[0]["present"] == [] and (cv2.imread(str(root / "truth" / "mover_masks" / "000000.png"), 0) == 0).all()


def test_the_third_mover_is_a_door_that_swings_about_its_hinge():
    movers = build_movers(3, 3, texture_px=16)
    door = movers[2]
    assert door.swing is not None and movers[0].swing is None and door.start == door.end
    poses = [door.world_from_mover(s) for s in np.linspace(door.t0, door.t1, 5)]
    hinge = np.asarray(door.start)
    for T in poses:  # the hinge stays, the leaf stands upright on the floor
        assert np.allclose(T[:2, 3], hinge) and np.allclose(T[:3, 2], [0, 0, 1])
    yaw = [np.arctan2(T[1, 0], T[0, 0]) for T in (poses[0], poses[-1])]
    turned = abs((yaw[1] - yaw[0] + np.pi) % (2 * np.pi) - np.pi)
    assert np.radians(90) < turned < np.radians(180)
    assert door.world_from_mover(door.t1 + 0.01) is None
    tri = mover_triangles([door], 0.5 * (door.t0 + door.t1))
    assert tri is not None and tri[0][:, 2].min() >= -1e-9 and tri[0][:, 2].max() > 1.9
