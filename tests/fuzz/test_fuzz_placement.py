"""Fuzzing the placement inputs: --at PHOTO:u,v | x,y,z, --position/--rotation x,y,z, --placement JSON files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from occlusar.render.placement import AtPixel, AtPoint, parse_at
from occlusar.render.placement_file import FORMAT, PlacedObject, read_placement_file
from occlusar.render.virtual import Placement, parse_triple, read_placement_json
from tests.fuzz.conftest import examples, fresh_dir, parse, untouched
from tests.fuzz.strategies import (
    JSON_SCALAR,
    JSON_VALUE,
    NUMBER_TEXT,
    TOKEN,
    WORD,
    dumps,
    matrix,
    mutated,
    text_or_bytes,
)

AT_TEXT = st.one_of(
    st.tuples(WORD, NUMBER_TEXT, NUMBER_TEXT).map(lambda t: f"{t[0]}:{t[1]},{t[2]}"),
    st.tuples(NUMBER_TEXT, NUMBER_TEXT, NUMBER_TEXT).map(",".join),
    st.tuples(st.sampled_from(["photo_015.jpg", "a:b.jpg", "", " ", "C:\\x.jpg"]), st.floats(), st.floats()).map(
        lambda t: f"{t[0]}:{t[1]},{t[2]}"
    ),
    st.lists(TOKEN, max_size=5).map(":".join),
    st.text(max_size=30),
)


@examples(500)
@given(text=AT_TEXT)
def test_at_option(text):
    c = parse(parse_at, text)
    if c.error is None:
        v = c.value
        assert isinstance(v, (AtPixel, AtPoint))
        nums = v.uv if isinstance(v, AtPixel) else v.xyz
        assert all(isinstance(x, float) and math.isfinite(x) for x in nums)
        if isinstance(v, AtPixel):
            assert v.photo
        str(v)  # printable in the summary
    else:
        assert c.error.startswith("--at ")


@examples(300)
@given(
    text=st.one_of(st.lists(NUMBER_TEXT, max_size=5).map(",".join), st.text(max_size=20)),
    what=st.sampled_from(["position", "rotation"]),
)
def test_triple_option(text, what):
    c = parse(parse_triple, text, what)
    if c.error is None:
        assert len(c.value) == 3 and all(math.isfinite(x) for x in c.value)
    else:
        assert c.error.startswith(f"--{what}")


def _placement_doc():
    triple = st.one_of(
        st.lists(st.floats(-100, 100), min_size=3, max_size=3),
        JSON_VALUE,
        st.lists(JSON_SCALAR, max_size=4),
        st.text(max_size=12),
    )
    good = st.fixed_dictionaries(
        {},
        optional={
            "position": st.lists(st.floats(-10, 10), min_size=3, max_size=3),
            "rotation_deg": st.lists(st.floats(-360, 360), min_size=3, max_size=3),
            "scale": st.floats(0.01, 10),
        },
    )
    one = mutated(
        good,
        {
            "position": triple,
            "rotation_deg": triple,
            "rotation": triple,
            "scale": st.one_of(JSON_SCALAR, JSON_VALUE),
            "matrix": st.one_of(matrix(4, 4), JSON_VALUE),
            "colour": JSON_SCALAR,
        },
    )
    keyed = st.dictionaries(
        st.sampled_from(["box.obj", "box", "chair.obj", "other", ""]), st.one_of(one, JSON_VALUE), max_size=3
    )
    return st.one_of(one, one, keyed, JSON_VALUE)


@examples(400)
@given(data=text_or_bytes(_placement_doc().map(dumps)))
def test_placement_json(tmp_path, data):
    d = fresh_dir(tmp_path)
    p = d / "placement.json"
    p.write_bytes(data)
    objs = [Path("/models/box.obj"), Path("/models/chair.obj")]
    with untouched(d):
        c = parse(read_placement_json, p, objs)
    if c.error is None:
        assert len(c.value) == len(objs)
        for pl in c.value:
            assert isinstance(pl, Placement)
            T = pl.world_from_object()
            assert T.shape == (4, 4) and np.all(np.isfinite(T))
    else:
        assert str(p) in c.error


def _placement_file_doc():
    num = st.one_of(st.floats(-360, 360), JSON_SCALAR)
    good_obj = st.fixed_dictionaries(
        {
            "name": st.sampled_from(["stove", "chair"]),
            "obj": st.sampled_from(["/m/box.obj", "box.obj"]),
            "at": st.sampled_from(["1.2,0.4,0", "photo_015.jpg:303,250"]),
            "scene_from_object": st.just([[1, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
        },
        optional={
            "yaw_deg": st.floats(-360, 360),
            "scale": st.floats(0.1, 10),
            "obj_up": st.sampled_from(["y", "z"]),
            "obj_units": st.sampled_from(["m", "cm", "mm"]),
            "anchor": st.sampled_from(["origin", "base"]),
        },
    )
    one = mutated(
        good_obj,
        {
            "name": JSON_VALUE,
            "obj": JSON_VALUE,
            "at": st.one_of(AT_TEXT, JSON_SCALAR),
            "scene_from_object": st.one_of(matrix(4, 4), JSON_VALUE),
            "yaw_deg": num,
            "scale": num,
            "obj_up": JSON_SCALAR,
            "obj_units": JSON_SCALAR,
            "anchor": JSON_SCALAR,
            "extra": JSON_SCALAR,
        },
    )
    doc = st.fixed_dictionaries(
        {"format": st.just(FORMAT), "version": st.just(1), "objects": st.lists(one, max_size=3)},
        optional={"units": JSON_SCALAR},
    )
    return st.one_of(doc, doc, mutated(doc, {"format": JSON_SCALAR, "version": JSON_SCALAR, "objects": JSON_VALUE}))


@examples(400)
@given(data=text_or_bytes(_placement_file_doc().map(dumps)))
def test_studio_placement_file(tmp_path, data):
    d = fresh_dir(tmp_path)
    p = d / "placement.json"
    p.write_bytes(data)
    with untouched(d):
        c = parse(read_placement_file, p)
    if c.error is None:
        objects, units = c.value
        assert isinstance(units, str)
        for o in objects:
            assert isinstance(o, PlacedObject)
            M = o.matrix()
            assert M.shape == (4, 4) and np.all(np.isfinite(M))
            assert math.isfinite(o.yaw_deg) and o.scale > 0
            parse_at(o.at)
            o.cli_options()
