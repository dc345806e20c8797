"""The placement file: written and read back exactly, the same matrix as the equivalent composite options, and
one line for every malformed or mismatched file."""

import json

import numpy as np
import pytest

from occlusar.errors import InputError
from occlusar.render.placement import parse_at, scene_from_object
from occlusar.render.placement_file import PlacedObject, matrices_for, place, read_placement_file, write_placement_file

BOUNDS = np.array([[-0.2, 0.0, -0.1], [0.2, 0.5, 0.1]])  # a y-up OBJ, 50 cm tall


def _objects(tmp_path):
    a = place(
        "stove",
        tmp_path / "stove.obj",
        (1.25, -0.5, 0.0),
        "1.25,-0.5,0.0",
        yaw_deg=30.0,
        scale=1.5,
        obj_up="y",
        obj_units="cm",
        anchor="base",
        bounds=BOUNDS,
    )
    b = place("lamp", tmp_path / "lamp.obj", (0.1, 0.2, 0.3), "photo_003.jpg:12.5,40.5", obj_up="z")
    return [a, b]


def test_written_and_read_back_exactly(tmp_path):
    objs = _objects(tmp_path)
    path = write_placement_file(tmp_path / "ws" / "placement.json", objs, "metres")
    back, units = read_placement_file(path)
    assert back == objs and units == "metres"
    data = json.loads(path.read_text())
    assert data["format"] == "occlusar-placement" and data["version"] == 1


def test_the_matrix_is_what_the_options_build(tmp_path):
    a = _objects(tmp_path)[0]
    opts = a.cli_options()
    at, yaw, scale = parse_at(opts[1]), float(opts[3]), float(opts[5])
    M = scene_from_object(np.diag([scale, scale, scale, 1.0]), np.array(at.xyz), yaw, opts[7], opts[9], bounds=BOUNDS)
    np.testing.assert_array_equal(a.matrix(), M)
    # the base point of the OBJ stands on the anchor, 1.5 x 50 cm tall along +z
    base = a.matrix() @ [0.0, 0.0, 0.0, 1.0]
    np.testing.assert_allclose(base[:3], [1.25, -0.5, 0.0], atol=1e-12)
    top = a.matrix() @ [0.0, 0.5, 0.0, 1.0]
    np.testing.assert_allclose(top[2], 1.5 * 0.005, atol=1e-12)


def test_matched_to_the_virtual_objects_in_order(tmp_path):
    objs = _objects(tmp_path)
    Ms = matrices_for(objs, [tmp_path / "x" / "stove.obj", tmp_path / "lamp.obj"], "f")
    np.testing.assert_array_equal(Ms[1], objs[1].matrix())
    with pytest.raises(InputError, match="object 0 is stove.obj, but --virtual 1 is lamp.obj"):
        matrices_for(objs, [tmp_path / "lamp.obj", tmp_path / "stove.obj"], "f")
    with pytest.raises(InputError, match="places 2 objects .* but 1 --virtual"):
        matrices_for(objs, [tmp_path / "stove.obj"], "f")


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d.update(version=2), "version 2; this occlusar reads version 1"),
        (lambda d: d.pop("format"), "not an occlusar placement file"),
        (lambda d: d["objects"][0].update(scene_from_object=[[1, 2], [3, 4]]), "invertible 4x4"),
        (lambda d: d["objects"][0].update(at="here"), "expected PHOTO:u,v"),
        (lambda d: d["objects"][0].update(colour="red"), "unknown keys"),
        (lambda d: d["objects"][0].update(yaw_deg="north"), "yaw_deg must be a number"),
        (lambda d: d["objects"][0].pop("obj"), 'missing "obj"'),
    ],
)
def test_a_malformed_file_is_one_line(tmp_path, change, message):
    path = write_placement_file(tmp_path / "p.json", _objects(tmp_path), "metres")
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=message):
        read_placement_file(path)


def test_names_must_be_unique(tmp_path):
    a = _objects(tmp_path)[0]
    with pytest.raises(InputError, match="unique"):
        write_placement_file(tmp_path / "p.json", [a, a], "metres")
    assert not (tmp_path / "p.json").exists()


def test_not_json_is_one_line(tmp_path):
    (tmp_path / "p.json").write_text("{not json")
    with pytest.raises(InputError, match="is not JSON"):
        read_placement_file(tmp_path / "p.json")
    assert isinstance(_objects(tmp_path)[0], PlacedObject)


def test_composite_and_export_placement_option_reads_it(tmp_path):
    from occlusar.commands._placement_options import placements_from_options

    objs = _objects(tmp_path)
    path = write_placement_file(tmp_path / "p.json", objs, "metres")
    virtual = [tmp_path / "stove.obj", tmp_path / "lamp.obj"]
    placements = placements_from_options(virtual, (), (), (), path)  # what both commands call for --placement
    for pl, o in zip(placements, objs):
        np.testing.assert_array_equal(pl.world_from_object(), o.matrix())
    with pytest.raises(InputError, match="give the --virtual objects in the file's order"):
        placements_from_options(virtual[::-1], (), (), (), path)
