"""Fuzzing batch job files (bench/batch.read_jobs: YAML) and RGB-D folders (rgbd/io.open_rgbd: TUM rgb.txt /
depth.txt lists, Redwood color/ + depth/ folders, intrinsics.json)."""

from __future__ import annotations

import cv2
import numpy as np
from hypothesis import example, given
from hypothesis import strategies as st

from occlusar.bench.batch import read_jobs
from occlusar.bench.jobs import KIND_STEPS, Job
from occlusar.rgbd.io import RGBDSequence, open_rgbd
from tests.fuzz.conftest import examples, fresh_dir, parse, untouched
from tests.fuzz.strategies import (
    JSON_SCALAR,
    JSON_VALUE,
    NUMBER_TEXT,
    TOKEN,
    WORD,
    dumps,
    line_of,
    lines_file,
    text_or_bytes,
)

# ---- batch YAML -----------------------------------------------------------------------------------

YAML_SCALAR = st.one_of(JSON_SCALAR, st.sampled_from(["~", "yes", "no", "1e3", "0x1F", "2026-12-23", ".inf", ".nan"]))
YAML_VALUE = st.recursive(
    YAML_SCALAR,
    lambda c: st.one_of(
        st.lists(c, max_size=4), st.dictionaries(st.one_of(st.text(max_size=6), st.integers()), c, max_size=4)
    ),
    max_leaves=12,
)
KIND = st.one_of(st.sampled_from(sorted(KIND_STEPS)), YAML_SCALAR)
STEP = st.one_of(
    st.sampled_from(["reconstruct", "bare", "track", "composite", "composite_baselines", "fuse"]), YAML_SCALAR
)
GATES = st.one_of(
    st.dictionaries(
        st.sampled_from(["min_iou", "max_ate_cm", "min_registered", "nope"]),
        st.one_of(st.floats(), JSON_SCALAR),
        max_size=3,
    ),
    YAML_VALUE,
)
JOB = st.fixed_dictionaries(
    {
        "name": st.one_of(st.sampled_from(["a", "b", "sample", "../up", "a/b", ""]), YAML_SCALAR, YAML_VALUE),
        "kind": st.one_of(KIND, KIND, YAML_VALUE),
    },
    optional={
        "dataset": st.one_of(st.sampled_from(["data", "missing", "/", "..", "\x00x"]), YAML_SCALAR),
        "steps": st.one_of(st.lists(STEP, max_size=4), YAML_VALUE),
        "options": st.one_of(
            st.dictionaries(st.sampled_from(["seed", "photos", "frames", "max_frames"]), YAML_SCALAR, max_size=3),
            YAML_VALUE,
        ),
        "gates": GATES,
        "extra": YAML_SCALAR,
        7: YAML_SCALAR,
    },
)
DOC = st.one_of(
    st.fixed_dictionaries({"jobs": st.lists(JOB, max_size=4)}, optional={"out": YAML_SCALAR}),
    st.fixed_dictionaries({"jobs": st.lists(JOB, max_size=4)}, optional={"out": YAML_SCALAR}),
    YAML_VALUE,
)


def _yaml_text():
    import yaml

    dumped = DOC.map(lambda d: yaml.safe_dump(d, allow_unicode=True))
    junk = st.lists(
        st.one_of(
            TOKEN,
            st.sampled_from(
                [":", "- ", "&a", "*a", "!!python/object:os.system", "{", "[", "\t", "---", "...", "%YAML 1.1", "? "]
            ),
        ),
        max_size=12,
    ).map(" ".join)
    spliced = st.tuples(dumped, junk, st.integers(0, 300)).map(lambda t: t[0][: t[2]] + t[1] + t[0][t[2] :])
    return st.one_of(dumped, dumped, spliced, junk)


@examples(400)
@given(data=text_or_bytes(_yaml_text()))
@example(data=b'jobs:\n- name: "0\\r"\n  kind: photos\n  dataset: null\n  7: null\n')  # found by a campaign
@example(data=b"jobs:\n- {name: a, kind: synthetic, gates: {min_iou: 1" + b"0" * 400 + b"}}\n")
@example(data=b"jobs:\n- {name: a, kind: synthetic, gates: {min_iou: .nan}}\n")
def test_batch_jobs_file(tmp_path, data):
    d = fresh_dir(tmp_path)
    (d / "data").mkdir()
    p = d / "jobs.yaml"
    p.write_bytes(data)
    with untouched(d):
        c = parse(read_jobs, p)
    if c.error is None:
        jobs, doc = c.value
        assert jobs and all(isinstance(j, Job) for j in jobs)
        assert len({j.name for j in jobs}) == len(jobs)
        for j in jobs:
            assert j.kind in KIND_STEPS and set(j.steps) <= set(KIND_STEPS[j.kind])
            assert all(isinstance(v, float) for v in j.gates.values())
    else:
        assert str(p) in c.error or "job " in c.error


# ---- RGB-D folders -----------------------------------------------------------------------------------


def _png(depth: bool, size=(8, 6), value=1000) -> bytes:
    w, h = size
    img = np.full((h, w), value, np.uint16) if depth else np.full((h, w, 3), 90, np.uint8)
    return cv2.imencode(".png", img)[1].tobytes()


FILES = [
    "rgb/0.png",
    "rgb/1.png",
    "depth/0.png",
    "depth/1.png",
    "depth/bad.png",
    "rgb/missing.png",
    "../x.png",
    "/dev/null",
    "depth",
    "rgb/0.png extra",
]
LIST_LINE = st.one_of(
    line_of(NUMBER_TEXT, st.sampled_from(FILES)),
    line_of(st.floats(0, 1).map(repr), st.sampled_from(FILES)),
    line_of(NUMBER_TEXT),
    line_of(WORD, WORD),
)


@examples(250)
@given(
    rgb=text_or_bytes(lines_file(LIST_LINE, 6)),
    depth=text_or_bytes(lines_file(LIST_LINE, 6)),
    intrinsics=st.one_of(st.none(), JSON_VALUE.map(dumps), st.just('{"K": [[500,0,4],[0,500,3],[0,0,1]]}')),
    depth_kind=st.sampled_from(["u16", "u8", "empty", "garbage"]),
)
def test_tum_rgbd_folder(tmp_path, rgb, depth, intrinsics, depth_kind):
    d = fresh_dir(tmp_path)
    (d / "rgb").mkdir()
    (d / "depth").mkdir()
    for i in (0, 1):
        (d / "rgb" / f"{i}.png").write_bytes(_png(False))
        (d / "depth" / f"{i}.png").write_bytes(
            {"u16": _png(True), "u8": _png(False), "empty": _png(True, value=0), "garbage": b"\x89PNG not"}[depth_kind]
        )
    (d / "depth" / "bad.png").write_bytes(b"")
    (d / "rgb.txt").write_bytes(rgb)
    (d / "depth.txt").write_bytes(depth)
    if intrinsics is not None:
        (d / "intrinsics.json").write_text(intrinsics)
    with untouched(d):
        c = parse(open_rgbd, d)
        if c.error is None:
            _check_sequence(c.value)


@examples(150)
@given(
    colors=st.lists(st.sampled_from(["0.png", "1.jpg", "2.png", "a.PNG", "x.txt"]), unique=True, max_size=3),
    depths=st.lists(st.sampled_from(["0.png", "1.png", "2.png", "b.png", "y.jpg"]), unique=True, max_size=3),
    kind=st.sampled_from(["u16", "u8", "garbage", "other size"]),
)
def test_redwood_rgbd_folder(tmp_path, colors, depths, kind):
    d = fresh_dir(tmp_path)
    (d / "color").mkdir()
    (d / "depth").mkdir()
    for n in colors:
        (d / "color" / n).write_bytes(_png(False))
    for i, n in enumerate(depths):
        data = {"u16": _png(True), "u8": _png(False), "garbage": b"junk", "other size": _png(True, (8 + i, 6))}[kind]
        (d / "depth" / n).write_bytes(data)
    with untouched(d):
        c = parse(open_rgbd, d)
        if c.error is None:
            _check_sequence(c.value)


def _check_sequence(seq: RGBDSequence) -> None:
    """An opened sequence has frames and a camera; reading a frame works or raises FrameError (skipped)."""
    from occlusar.rgbd.io import FrameError

    assert len(seq) > 0 and seq.width > 0 and seq.height > 0
    assert seq.camera.width == seq.width and seq.camera.height == seq.height
    for f in seq.frames:
        try:
            rgb, depth = seq.read(f)
        except FrameError as e:
            assert "\n" not in str(e)
            continue
        assert rgb.shape == (seq.height, seq.width, 3) and depth.shape == (seq.height, seq.width)
