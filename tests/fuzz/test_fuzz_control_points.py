"""Fuzzing control points and reference solutions: text and MicMac XML points and pixel measures
(sfm/gcp.py), MicMac Orientation-*.xml folders (bench/micmac.py), reference camera centres (sfm/align.py)."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from occlusar.bench.micmac import read_micmac_centres
from occlusar.sfm.align import read_reference_centres
from occlusar.sfm.gcp import read_measures, read_points
from tests.fuzz.conftest import examples, fresh_dir, parse, untouched
from tests.fuzz.strategies import JSON_VALUE, NUMBER_TEXT, WORD, dumps, line_of, lines_file, matrix, text_or_bytes

NAME = st.one_of(st.sampled_from(["P1", "P2", "photo_000.jpg", "dir/photo_001.JPG", "a b", ""]), WORD)
XML_TEXT = st.one_of(st.lists(NUMBER_TEXT, max_size=4).map(" ".join), st.text(max_size=10), st.just(""))


def _esc(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _xml_text(s: str, raw: bool) -> str:
    return s if raw else _esc(s)


def _element(tag: str, child: st.SearchStrategy) -> st.SearchStrategy:
    return st.tuples(child, st.booleans()).map(lambda t: f"<{tag}>{_xml_text(t[0], t[1])}</{tag}>")


def _points_xml():
    one = st.tuples(_element("NamePt", NAME), _element("Pt", XML_TEXT), st.booleans()).map(
        lambda t: f"<OneAppuisDAF>{t[0]}{t[1] if t[2] else ''}</OneAppuisDAF>"
    )
    root = st.sampled_from(["DicoAppuisFlottant", "DicoAppuisFlottant", "SetOfMesureAppuisFlottants", "Other"])
    return _doc(root, one)


def _measures_xml():
    mes = st.tuples(_element("NamePt", NAME), _element("PtIm", XML_TEXT)).map(
        lambda t: f"<OneMesureAF1I>{t[0]}{t[1]}</OneMesureAF1I>"
    )
    im = st.tuples(_element("NameIm", NAME), st.lists(mes, max_size=3)).map(
        lambda t: f"<MesureAppuiFlottant1Im>{t[0]}{''.join(t[1])}</MesureAppuiFlottant1Im>"
    )
    root = st.sampled_from(["SetOfMesureAppuisFlottants", "SetOfMesureAppuisFlottants", "DicoAppuisFlottant"])
    return _doc(root, im)


def _doc(root: st.SearchStrategy, child: st.SearchStrategy):
    header = st.sampled_from(
        [
            "",
            '<?xml version="1.0" ?>\n',
            '<?xml version="1.0" encoding="UTF-8"?>',
            '<?xml version="1.0" encoding="UTF-16"?>',
            '<?xml version="1.0" encoding="nope"?>',
            '<!DOCTYPE x [<!ENTITY a "aaaa">]>',
        ]
    )
    doc = st.tuples(
        header, root, st.lists(child, max_size=4), st.sampled_from(["", "", "</x>", "<", "&a;", "]]>"])
    ).map(lambda t: f"{t[0]}<{t[1]}>{''.join(t[2])}</{t[1]}>{t[3]}")
    # cut short, as a file copied in part
    return st.one_of(doc, doc, st.tuples(doc, st.integers(0, 200)).map(lambda t: t[0][: t[1]]))


POINT_LINES = lines_file(
    st.one_of(
        line_of(NAME, NUMBER_TEXT, NUMBER_TEXT, NUMBER_TEXT), line_of(NAME, NAME, NUMBER_TEXT, NUMBER_TEXT, NUMBER_TEXT)
    ),
    8,
)
MEASURE_LINES = lines_file(
    st.one_of(line_of(NAME, NAME, NUMBER_TEXT, NUMBER_TEXT), line_of(NAME, NUMBER_TEXT, NUMBER_TEXT)), 8
)


def _check_table(c, path, width: int, nested: bool) -> None:
    if c.error is not None:
        assert str(path) in c.error
        return
    assert c.value, "an empty table must be an error"
    values = [v for m in c.value.values() for v in m.values()] if nested else list(c.value.values())
    for v in values:
        assert v.shape == (width,) and np.all(np.isfinite(v))


@examples(400)
@given(data=text_or_bytes(st.one_of(POINT_LINES, _points_xml())))
def test_control_points_file(tmp_path, data):
    d = fresh_dir(tmp_path)
    p = d / "points.txt"
    p.write_bytes(data)
    with untouched(d):
        c = parse(read_points, p)
    _check_table(c, p, 3, nested=False)


@examples(400)
@given(data=text_or_bytes(st.one_of(MEASURE_LINES, _measures_xml())))
def test_pixel_measures_file(tmp_path, data):
    d = fresh_dir(tmp_path)
    p = d / "measures.xml"
    p.write_bytes(data)
    with untouched(d):
        c = parse(read_measures, p)
    _check_table(c, p, 2, nested=True)


def _orientation_xml():
    centre = _element("Centre", XML_TEXT)
    body = st.one_of(
        centre.map(lambda c: f"<OrientationConique><Externe>{c}</Externe></OrientationConique>"),
        centre.map(lambda c: f"<OrientationConique>{c}</OrientationConique>"),
        st.text(max_size=30),
    )
    return st.one_of(body, st.tuples(body, st.integers(0, 60)).map(lambda t: t[0][: t[1]]))


@examples(200)
@given(
    files=st.dictionaries(
        st.sampled_from(
            [
                "Orientation-a.jpg.xml",
                "Orientation-b.JPG.xml",
                "Orientation-.xml",
                "Orientation-c.xml.xml",
                "orientation-d.xml",
                "Orientation-e.xml",
            ]
        ),
        text_or_bytes(_orientation_xml()),
        max_size=4,
    ),
    subdir=st.booleans(),
)
def test_micmac_orientation_folder(tmp_path, files, subdir):
    d = fresh_dir(tmp_path)
    for name, data in files.items():
        (d / name).write_bytes(data)
    if subdir:
        (d / "Orientation-dir.xml").mkdir()  # a folder with a matching name
    with untouched(d):
        c = parse(read_micmac_centres, d)
    if c.error is None:
        assert c.value and all(v.shape == (3,) and np.all(np.isfinite(v)) for v in c.value.values())


@examples(300)
@given(
    data=text_or_bytes(
        st.one_of(
            lines_file(line_of(NAME, NUMBER_TEXT, NUMBER_TEXT, NUMBER_TEXT), 6),
            st.dictionaries(NAME, st.one_of(matrix(4, 4), JSON_VALUE), max_size=3).map(dumps),
            JSON_VALUE.map(dumps),
        )
    ),
    suffix=st.sampled_from([".json", ".txt"]),
)
def test_reference_centres_file(tmp_path, data, suffix):
    d = fresh_dir(tmp_path)
    p = d / f"reference{suffix}"
    p.write_bytes(data)
    with untouched(d):
        c = parse(read_reference_centres, p)
    if c.error is None:
        assert all(v.shape == (3,) and np.all(np.isfinite(v)) for v in c.value.values())
    else:
        assert str(p) in c.error
