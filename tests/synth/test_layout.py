"""The generator's layout option: the default layout untouched, another one moves the objects and the sweep."""

import numpy as np
import trimesh

from occlusar.synth.layout import SHIFT_M, TURN_DEG, object_moves, place_objects, sweep
from occlusar.synth.scene import SceneMesh, video_path


def _meshes():
    return [
        SceneMesh("floor", trimesh.creation.box((10, 8, 0.01))),
        SceneMesh("box_left", trimesh.creation.box((0.5, 0.4, 0.5))),
        SceneMesh("cone", trimesh.creation.cone(radius=0.18, height=0.45)),
    ]


def test_default_layout_changes_nothing():
    ms = _meshes()
    before = [np.asarray(m.mesh.vertices).copy() for m in ms]
    assert object_moves(-1, [m.name for m in ms]) == {}
    place_objects(ms, -1)
    for b, m in zip(before, ms, strict=True):
        assert np.array_equal(b, m.mesh.vertices)
    assert sweep(-1, video_path) is video_path


def test_layout_moves_objects_on_the_floor_within_limits():
    ms = _meshes()
    before = [np.asarray(m.mesh.vertices).copy() for m in ms]
    place_objects(ms, 3)
    assert np.array_equal(before[0], ms[0].mesh.vertices)  # the floor stays
    for b, m in zip(before[1:], ms[1:], strict=True):
        v = np.asarray(m.mesh.vertices)
        assert np.allclose(np.sort(b[:, 2]), np.sort(v[:, 2]))  # turned about the vertical only
        d = v.mean(0) - b.mean(0)
        assert 0 < np.abs(d[:2]).max() <= SHIFT_M + 1e-9
        assert not np.allclose(b, v)
    # the same layout number gives the same moves, another one others
    a, b2, c = (object_moves(k, ["box_left"])["box_left"] for k in (3, 3, 4))
    assert np.array_equal(a, b2) and not np.allclose(a, c)
    turn = np.degrees(np.arctan2(a[1, 0], a[0, 0]))
    assert abs(turn) <= TURN_DEG


def test_layout_draws_another_sweep():
    base = video_path(5)
    for k in (0, 1, 2):
        poses = sweep(k, video_path)(5)
        assert len(poses) == 5
        assert not np.allclose(np.stack(poses), np.stack(base))
    assert np.allclose(np.stack(sweep(1, video_path)(5)), np.stack(sweep(1, video_path)(5)))
