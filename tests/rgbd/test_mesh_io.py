"""The mesh writers: trimesh reads back the same vertices, colours and faces."""

import numpy as np
import pytest
import trimesh

from occlusar.rgbd.mesh_io import obj_bytes, ply_bytes, write_obj, write_ply


def test_obj_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    v = rng.uniform(-3, 3, (500, 3))
    v[0] = (0.0, -0.0000004, 12345.25)  # zero, a negative that rounds to zero, a large integer part
    c = rng.integers(0, 256, (500, 3)) / 255.0
    f = rng.integers(0, 500, (900, 3))
    write_obj(tmp_path / "m.obj", v, f, c)
    m = trimesh.load(tmp_path / "m.obj", process=False)
    assert np.abs(m.vertices - v).max() <= 5.1e-7
    assert np.array_equal(m.faces, f)
    assert np.array_equal(np.asarray(m.visual.vertex_colors)[:, :3], np.round(c * 255).astype(np.uint8))
    assert b"v 0.000000 0.000000 12345.250000 " in obj_bytes(v, f, c)


def test_obj_rejects_bad_shapes():
    with pytest.raises(ValueError):
        obj_bytes(np.zeros((3, 2)), np.zeros((1, 3), int), np.zeros((3, 3)))
    with pytest.raises(ValueError):
        obj_bytes(np.full((3, 3), np.nan), np.zeros((1, 3), int), np.zeros((3, 3)))


def test_ply_is_trimeshs_own_layout_and_reads_back(tmp_path):
    rng = np.random.default_rng(2)
    v = rng.uniform(-3, 3, (400, 3))
    rgba = rng.integers(0, 256, (400, 4)).astype(np.uint8)
    f = rng.integers(0, 400, (700, 3))
    write_ply(tmp_path / "m.ply", v, f, rgba)
    m = trimesh.load(tmp_path / "m.ply", process=False)
    assert np.array_equal(m.vertices, v.astype(np.float32))
    assert np.array_equal(m.faces, f)
    assert np.array_equal(np.asarray(m.visual.vertex_colors), rgba)
    # byte for byte what trimesh's export writes, but for the comment line
    theirs = trimesh.Trimesh(v, f, vertex_colors=rgba, process=False).export(file_type="ply")
    (head_t, body_t), (head_o, body_o) = (b.split(b"end_header\n", 1) for b in (theirs, ply_bytes(v, f, rgba)))
    assert body_o == body_t

    def lines(head):
        return [ln for ln in head.split(b"\n") if not ln.startswith(b"comment")]

    assert lines(head_o) == lines(head_t)
    with pytest.raises(ValueError):
        ply_bytes(v, f, rgba[:, :3])
