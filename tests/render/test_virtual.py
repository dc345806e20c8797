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


TRIANGLE = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"


@pytest.mark.parametrize(
    "face, message",
    [
        ("f 1 2 7", r"bad\.obj, line 4: face 'f 1 2 7' refers to v 7, but there are 3 v lines in the file"),
        ("f 1 2 -9", r"line 4: face 'f 1 2 -9' refers to v -9, but there are 3 v lines before it"),
        ("f 1 2 3\nv 0 0 1\nf 4 2 12", r"line 6: face 'f 4 2 12' refers to v 12, but there are 4 v lines"),
    ],
)
def test_face_index_out_of_range_names_the_file_and_the_face(tmp_path, face, message):
    bad = tmp_path / "bad.obj"
    bad.write_text(TRIANGLE + face + "\n")
    with pytest.raises(InputError, match=message) as e:
        load_virtual(bad)
    assert "IndexError" not in str(e.value) and "\n" not in str(e.value)


def test_missing_mtl_or_texture_warns_once_naming_the_file(tmp_path, caplog, textured_obj):
    (tmp_path / "nomtl.obj").write_text("mtllib gone.mtl\nusemtl red\n" + TRIANGLE + "f 1 2 3\nf 3 2 1\n")
    with caplog.at_level("WARNING", logger="occlusar"):
        load_virtual(tmp_path / "nomtl.obj")
    assert [r.getMessage() for r in caplog.records] == [
        "virtual object nomtl.obj: material library gone.mtl not found, drawn grey"
    ]
    caplog.clear()
    (texture,) = [p for p in textured_obj.parent.iterdir() if p.suffix in (".png", ".jpg", ".jpeg")]
    texture.unlink()
    with caplog.at_level("WARNING", logger="occlusar"):
        load_virtual(textured_obj)
    assert [r.getMessage() for r in caplog.records] == [
        f"virtual object crate.obj: texture {texture.name} not found, drawn in the material's plain colour"
    ]


def test_complete_obj_gives_no_material_warning(textured_obj, caplog):
    with caplog.at_level("WARNING", logger="occlusar"):
        load_virtual(textured_obj)
    assert not caplog.records


@pytest.mark.parametrize(
    "placement, message",
    [
        ({"scale": "big"}, "scale must be a number, got 'big'"),
        ({"scale": -1}, "scale must be positive"),
        ({"position": [1, "x", 3]}, "position must be three numbers"),
        ({"matrix": [[1, 0], "no"]}, "matrix must be 4x4 numbers"),
    ],
)
def test_bad_placement_values_are_one_line_errors(tmp_path, textured_obj, placement, message):
    p = tmp_path / "place.json"
    p.write_text(json.dumps(placement))
    with pytest.raises(InputError, match=message):
        read_placement_json(p, [textured_obj])
    p.write_bytes(b"\x00\xff binary")
    with pytest.raises(InputError, match="is not JSON"):
        read_placement_json(p, [textured_obj])
