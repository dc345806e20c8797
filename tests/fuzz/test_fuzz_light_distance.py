"""Fuzzing the inputs of the light and the known distance: `composite --light FILE` (light.json) and
`--light-dir x,y,z`, `reconstruct --known-distance A B METRES` and the WS/known_distance.json it keeps, and a
video workspace's keyframes.json as tracking reads it."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from occlusar.composite.light_pass import resolve_light
from occlusar.light.model import KeyLight, SceneLight, headlight, parse_direction, read_light, to_dict
from occlusar.pipeline.known_distance import FILE_NAME, check_metres, read_known_distance
from occlusar.render.placement import parse_at
from occlusar.track.keyframed import keyframe_anchors, keyframe_record
from occlusar.workspace import Workspace
from tests.fuzz.conftest import examples, fresh_dir, parse, untouched
from tests.fuzz.strategies import JSON_SCALAR, JSON_VALUE, NUMBER_TEXT, dumps, matrix, mutated, text_or_bytes
from tests.fuzz.test_fuzz_placement import AT_TEXT

NUM = st.one_of(st.floats(-10, 10), JSON_SCALAR)
TRIPLE = st.one_of(st.lists(st.floats(-2, 2), min_size=3, max_size=3), st.lists(JSON_SCALAR, max_size=4), JSON_VALUE)


def _light_doc():
    sun = KeyLight("directional", (0.3, -0.2, 0.93), (1.0, 0.9, 0.8), 2.5, size=0.02)
    lamp = KeyLight("point", (0.0, 0.0, 1.0), (1.0, 1.0, 1.0), 1.0, position=(0.5, 0.5, 2.0), reference_distance=2.0)
    base = to_dict(SceneLight(headlight().sh, (sun, lamp), "fixture", {}))
    key = mutated(
        st.sampled_from(base["keys"]),
        {
            "kind": st.one_of(st.sampled_from(["directional", "point", "spot"]), JSON_SCALAR),
            "direction": TRIPLE,
            "position": TRIPLE,
            "colour": TRIPLE,
            "intensity": NUM,
            "reference_distance": NUM,
            "size": NUM,
            "confidence": NUM,
            "relative_to_ambient": NUM,
        },
    )
    ambient = mutated(
        st.just(base["ambient"]), {"sh": st.one_of(matrix(9, 3), JSON_VALUE), "mean": TRIPLE, "basis": JSON_SCALAR}
    )
    doc = st.fixed_dictionaries(
        {"version": st.just(1), "ambient": ambient, "keys": st.lists(key, max_size=3)},
        optional={"albedo_scale": JSON_SCALAR, "stats": st.one_of(JSON_VALUE, st.just({"source": "x"}))},
    )
    return st.one_of(doc, doc, doc, mutated(doc, {"ambient": JSON_VALUE, "keys": JSON_VALUE, "version": JSON_SCALAR}))


def _sane_light(light: SceneLight) -> None:
    sh = np.asarray(light.sh, np.float64)
    assert sh.shape == (9, 3) and np.all(np.isfinite(sh))
    for k in light.keys:
        assert k.kind in ("directional", "point")
        assert abs(np.linalg.norm(k.direction) - 1.0) < 1e-6
        nums = [*k.colour, k.intensity, k.size, k.confidence, k.relative_to_ambient]
        if k.kind == "point":
            nums += [*k.position, k.reference_distance]
            assert k.reference_distance > 0
        assert all(isinstance(v, float) and math.isfinite(v) for v in nums), k
    str(light.albedo_scale), dict(light.stats)


@examples(400)
@given(data=text_or_bytes(_light_doc().map(dumps)), light_dir=st.one_of(st.none(), st.just("0.2,0.1,1")))
def test_light_file(tmp_path, data, light_dir):
    d = fresh_dir(tmp_path)
    p = d / "light.json"
    p.write_bytes(data)
    with untouched(d):
        c = parse(read_light, p)
        through_option = parse(resolve_light, str(p), light_dir, None)  # what composite --light FILE does
    if c.error is None:
        _sane_light(c.value)
        assert through_option.error is None
        _sane_light(through_option.value[0])
    else:
        assert str(p) in c.error and through_option.error == c.error


@examples(300)
@given(text=st.one_of(st.lists(NUMBER_TEXT, max_size=4).map(",".join), st.text(max_size=20)))
def test_light_dir_option(text):
    c = parse(parse_direction, text)
    if c.error is None:
        assert c.value.shape == (3,) and np.all(np.isfinite(c.value))
        assert abs(np.linalg.norm(c.value) - 1.0) < 1e-9
    else:
        assert c.error.startswith("--light-dir ")


@examples(300)
@given(a=AT_TEXT, b=AT_TEXT, metres=st.one_of(st.floats(), NUMBER_TEXT, JSON_SCALAR))
def test_known_distance_option(a, b, metres):
    # reconstruct checks the three values before any work (commands/reconstruct.py: _known_distance)
    checks = [parse(parse_at, a), parse(parse_at, b), parse(check_metres, metres)]
    if checks[2].error is None:
        assert isinstance(checks[2].value, float) and math.isfinite(checks[2].value) and checks[2].value > 0
    else:
        assert checks[2].error.startswith("known distance: ")


def _known_distance_doc():
    good = st.fixed_dictionaries(
        {
            "version": st.just(1),
            "a": st.sampled_from(["photo_003.jpg:412.5,300.5", "0.1,0.2,0.3"]),
            "b": st.just("1,2,3"),
            "metres": st.floats(0.01, 100),
            "a_sfm": st.lists(st.floats(-10, 10), min_size=3, max_size=3),
            "b_sfm": st.lists(st.floats(-10, 10), min_size=3, max_size=3),
        }
    )
    junk = {k: JSON_VALUE for k in ("a", "b")} | {"metres": NUM, "a_sfm": TRIPLE, "b_sfm": TRIPLE}
    return st.one_of(good, mutated(good, junk | {"version": JSON_SCALAR}), JSON_VALUE)


@examples(300)
@given(data=text_or_bytes(_known_distance_doc().map(dumps)))
def test_known_distance_file(tmp_path, data):
    d = fresh_dir(tmp_path)
    ws = Workspace(d)
    (d / FILE_NAME).write_bytes(data)
    with untouched(d):
        c = parse(read_known_distance, ws)
    if c.error is None:
        kd = c.value
        assert math.isfinite(kd.metres) and kd.metres > 0
        assert all(math.isfinite(v) for v in (*kd.a_sfm, *kd.b_sfm))
        kd.as_config()
    else:
        assert str(d / FILE_NAME) in c.error


def _keyframes_doc():
    kf = mutated(
        st.fixed_dictionaries(
            {"name": st.sampled_from(["kf_0000.jpg", "kf_0010.jpg"]), "frame": st.integers(0, 50)},
            optional={"time_s": st.floats(0, 5), "sharpness": st.floats(0, 500)},
        ),
        {"name": JSON_VALUE, "frame": NUM},
    )
    good = st.fixed_dictionaries({"version": st.just(1), "frames": st.integers(1, 60), "keyframes": st.lists(kf)})
    return st.one_of(good, good, mutated(good, {"keyframes": JSON_VALUE, "version": JSON_SCALAR}), JSON_VALUE)


@examples(300)
@given(data=text_or_bytes(_keyframes_doc().map(dumps)))
def test_keyframes_record(tmp_path, data):
    d = fresh_dir(tmp_path)
    ws = SimpleNamespace(source={"kind": "video"}, keyframes_path=d / "keyframes.json")  # what it reads of one
    ws.keyframes_path.write_bytes(data)
    tmap = SimpleNamespace(image_names=["kf_0000.jpg", "kf_0010.jpg"])
    with untouched(d):
        c = parse(lambda: (lambda r: None if r is None else keyframe_anchors(tmap, r))(keyframe_record(ws)))
    assert c.error is None  # a damaged record is a warning and the video is tracked as any other
    if c.value is not None:
        assert all(isinstance(f, int) and f >= 0 and r in (0, 1) for f, r in c.value.items())
