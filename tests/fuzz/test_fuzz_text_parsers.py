"""Fuzzing the small text parsers: TUM pose files, --intrinsics (text, JSON, K files), --at and x,y,z options.

Each case parses into a sane value or raises OcclusarError with one line (tests/fuzz/conftest.py);
files are checksummed around the call.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from occlusar.camera import COLMAP, CONVENTIONS, OPENCV, Camera, parse_intrinsics, read_intrinsics_file
from occlusar.poses_io import read_tum
from tests.fuzz.conftest import examples, fresh_dir, parse, untouched
from tests.fuzz.strategies import (
    JSON_SCALAR,
    JSON_VALUE,
    NUMBER_TEXT,
    TOKEN,
    dumps,
    line_of,
    lines_file,
    matrix,
    mutated,
    text_or_bytes,
)


def _write(tmp_path, name: str, data: bytes | str):
    d = fresh_dir(tmp_path)
    p = d / name
    p.write_bytes(data if isinstance(data, bytes) else data.encode("utf-8", errors="surrogatepass"))
    return d, p


# ---- TUM pose files ------------------------------------------------------------------------------

TUM_LINE = st.one_of(
    line_of(*[NUMBER_TEXT] * 8),
    line_of(*[NUMBER_TEXT] * 8),
    st.lists(NUMBER_TEXT, min_size=6, max_size=10).map(" ".join),
)


@examples(400)
@given(data=text_or_bytes(lines_file(TUM_LINE, 10)))
def test_tum_pose_file(tmp_path, data):
    d, p = _write(tmp_path, "poses.txt", data)
    with untouched(d):
        c = parse(read_tum, p)
    if c.error is None:
        times, world_from_cam = c.value
        assert times.shape == (len(world_from_cam),) and world_from_cam.shape[1:] == (4, 4)
        assert np.all(np.isfinite(times))
        for T in world_from_cam:
            assert np.all(np.isnan(T)) or (
                np.all(np.isfinite(T)) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
            )
    else:
        assert str(p) in c.error


# ---- --intrinsics ---------------------------------------------------------------------------------


def _sane(cam: Camera) -> None:
    assert isinstance(cam, Camera)
    assert all(math.isfinite(v) for v in (cam.fx, cam.fy, cam.cx, cam.cy, *cam.dist))
    assert cam.fx > 0 and cam.fy > 0 and len(cam.dist) == 4
    assert (cam.width is None) == (cam.height is None)
    if cam.width is not None:
        assert isinstance(cam.width, int) and cam.width > 0 and cam.height > 0


INTRINSICS_TEXT = st.one_of(
    st.lists(NUMBER_TEXT, min_size=0, max_size=10).map(",".join),
    st.lists(st.floats(-2000, 2000), min_size=4, max_size=8).map(lambda v: ",".join(f"{x:g}" for x in v)),
    st.lists(TOKEN, max_size=6).map(" ".join),
    st.sampled_from(["K.txt", "nope.json", "a/b", "/", ".", "..", "~", "-", "--intrinsics", "1,2,3,4,"]),
)


@examples(400)
@given(text=INTRINSICS_TEXT, convention=st.sampled_from(CONVENTIONS))
def test_intrinsics_text(tmp_path, monkeypatch, text, convention):
    monkeypatch.chdir(fresh_dir(tmp_path))  # a relative name must not find a file of this tree
    c = parse(parse_intrinsics, text, convention)
    if c.error is None:
        _sane(c.value)
    else:
        assert "--intrinsics" in c.error


def _k_json():
    k = matrix(3, 3)
    size = st.one_of(st.integers(-10, 5000), st.floats(allow_nan=True), JSON_SCALAR)
    body = st.fixed_dictionaries(
        {},
        optional={
            "K": k,
            "intrinsic_matrix": st.one_of(matrix(1, 9).map(lambda m: m[0] if m else m), k),
            "width": size,
            "height": size,
            "dist": st.one_of(st.lists(JSON_SCALAR, max_size=6), JSON_VALUE),
            "convention": st.one_of(st.sampled_from(["OpenCV", "colmap", "opencv (0,0)", ""]), JSON_SCALAR),
            "video": JSON_VALUE,
        },
    )
    well_formed = st.tuples(
        st.floats(1, 3000),
        st.floats(1, 3000),
        st.floats(0, 2000),
        st.floats(0, 2000),
        st.integers(1, 4000),
        st.integers(1, 4000),
    ).map(lambda t: {"K": [[t[0], 0, t[2]], [0, t[1], t[3]], [0, 0, 1]], "width": t[4], "height": t[5]})
    bad_field = mutated(
        well_formed,
        {
            "K": k,
            "width": size,
            "height": size,
            "convention": JSON_SCALAR,
            "dist": st.one_of(st.lists(JSON_SCALAR, max_size=6), JSON_VALUE, st.lists(st.floats(), max_size=5)),
        },
    )
    nested = st.one_of(body, well_formed, bad_field).map(lambda b: {"video": b})
    return st.one_of(body, well_formed, bad_field, bad_field, nested, JSON_VALUE)


@examples(400)
@given(doc=_k_json(), name=st.sampled_from(["intr.json", "intr.txt", "K"]), convention=st.sampled_from(CONVENTIONS))
def test_intrinsics_json_file(tmp_path, doc, name, convention):
    d, p = _write(tmp_path, name, dumps(doc))
    with untouched(d):
        c = parse(parse_intrinsics, str(p), convention)
    if c.error is None:
        _sane(c.value)
    else:
        assert str(p) in c.error


K_TEXT = st.one_of(
    st.lists(NUMBER_TEXT, min_size=9, max_size=9).map(lambda v: "\n".join(" ".join(v[i : i + 3]) for i in (0, 3, 6))),
    st.tuples(st.floats(1, 3000), st.floats(1, 3000), st.floats(-10, 2000), st.floats(-10, 2000)).map(
        lambda t: f"{t[0]} 0 {t[2]}\n0 {t[1]} {t[3]}\n0 0 1\n"
    ),
    lines_file(line_of(NUMBER_TEXT, NUMBER_TEXT, NUMBER_TEXT), 4),
)


@examples(300)
@given(data=text_or_bytes(K_TEXT), convention=st.sampled_from([COLMAP, OPENCV]))
def test_intrinsics_k_file(tmp_path, data, convention):
    d, p = _write(tmp_path, "K.txt", data)
    with untouched(d):
        c = parse(read_intrinsics_file, p, convention)
    if c.error is None:
        _sane(c.value)
    else:
        assert str(p) in c.error
