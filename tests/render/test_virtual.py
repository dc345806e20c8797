"""Virtual OBJ loading (MTL + texture), placement composition, and one-line errors on bad files."""

import json

import numpy as np
import pytest
import trimesh
from PIL import Image

from occlusar.errors import InputError
from occlusar.render.virtual import Placement, load_virtual, read_placement_json


@pytest.fixture
def textured_obj(tmp_path):
    m = trimesh.creation.box((1.0, 2.0, 0.5))
    rng = np.random.default_rng(0)
    img = Image.fromarray((rng.random((8, 8, 3)) * 255).astype(np.uint8))
    m.visual = trimesh.visual.TextureVisuals(uv=rng.random((len(m.vertices), 2)), image=img)
    path = tmp_path / "crate.obj"
    m.export(path)
    return path


def test_obj_with_mtl_and_texture_loads_in_reconstruction_coordinates(textured_obj):
    assert any(p.suffix == ".mtl" for p in textured_obj.parent.iterdir())
    obj = load_virtual(textured_obj)
    g = next(iter(obj.scene.geometry.values()))
    assert g.visual.material.image is not None and g.visual.material.image.size == (8, 8)
    assert np.allclose(obj.world_from_object, np.eye(4))
    c = obj.corners_world()
    assert np.allclose(c.min(0), [-0.5, -1.0, -0.25]) and np.allclose(c.max(0), [0.5, 1.0, 0.25])


def test_placement_scales_rotates_about_origin_then_translates(textured_obj):
    obj = load_virtual(textured_obj, Placement(position=(10, 0, 0), rotation_deg=(0, 0, 90), scale=2.0))
    c = obj.corners_world()
    # scaled x2 -> (2, 4, 1) extents; rotated 90 deg about z -> (4, 2, 1); moved to x = 10
    assert np.allclose(c.min(0), [8.0, -1.0, -0.5]) and np.allclose(c.max(0), [12.0, 1.0, 0.5])


def test_placement_json_single_or_per_object(tmp_path, textured_obj):
    p = tmp_path / "place.json"
    p.write_text(json.dumps({"position": [1, 2, 3], "scale": 0.5}))
    (pl,) = read_placement_json(p, [textured_obj])
    assert np.allclose(pl.world_from_object()[:3, 3], [1, 2, 3]) and pl.scale == 0.5
    p.write_text(json.dumps({"crate.obj": {"rotation_deg": [90, 0, 0]}}))
    (pl,) = read_placement_json(p, [textured_obj])
    assert np.allclose(pl.world_from_object()[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    p.write_text(json.dumps({"other.obj": {}}))
    with pytest.raises(InputError, match="other.obj"):
        read_placement_json(p, [textured_obj])


def test_missing_and_garbage_obj_name_the_file(tmp_path):
    with pytest.raises(InputError, match="nothere.obj"):
        load_virtual(tmp_path / "nothere.obj")
    bad = tmp_path / "bad.obj"
    bad.write_bytes(b"garbage \x00\x01 not an obj\nv 1 2\n")
    with pytest.raises(InputError, match="bad.obj"):
        load_virtual(bad)
