"""hypothesis strategies for parser inputs: numbers as users write them, tokens, lines, JSON values."""

from __future__ import annotations

import json

from hypothesis import strategies as st

# numbers as text: plain, signed, exponents (huge ones overflow to inf), nan/inf spelled out
_FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)
NUMBER_TEXT = st.one_of(
    st.integers(-(10**6), 10**6).map(str),
    _FLOATS.map(repr),
    st.floats(-1e4, 1e4, allow_nan=False).map(lambda v: f"{v:.6g}"),
    st.sampled_from(
        [
            "nan",
            "NaN",
            "inf",
            "-inf",
            "Infinity",
            "1e999",
            "-1e999",
            "0",
            "-0",
            "1e-320",
            "+.5",
            "1_000",
            "0x10",
            "١٢",
            "1,5",
            "",
            " ",
        ]
    ),
)
WORD = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\n\r"), min_size=1, max_size=12)
TOKEN = st.one_of(NUMBER_TEXT, WORD, st.sampled_from(["#", "//", "<", ">", "{", "}", "\\", "\t", "\x00", "\ufeff"]))


def line_of(*parts: st.SearchStrategy) -> st.SearchStrategy:
    """A line of the given token strategies joined by a separator."""
    return st.tuples(st.sampled_from([" ", "  ", "\t", ",", ", "]), st.tuples(*parts)).map(lambda sp: sp[0].join(sp[1]))


def lines_file(line: st.SearchStrategy, max_lines: int = 12) -> st.SearchStrategy:
    """Text of up to `max_lines` lines of `line`, with comments, blank lines and junk mixed in."""
    any_line = st.one_of(
        line, line, line, st.just(""), st.just("# a comment"), st.lists(TOKEN, max_size=10).map(" ".join)
    )
    return st.tuples(st.lists(any_line, max_size=max_lines), st.sampled_from(["\n", "\r\n", "\r"]), st.booleans()).map(
        lambda t: t[1].join(t[0]) + (t[1] if t[2] else "")
    )


RAW_BYTES = st.one_of(
    st.binary(max_size=300), st.sampled_from([b"", b"\x00" * 16, b"\xff\xfe\x00\x00", b"\x89PNG\r\n"])
)


def text_or_bytes(text: st.SearchStrategy) -> st.SearchStrategy:
    """Mostly `text` (encoded UTF-8, sometimes Latin-1 or UTF-16), sometimes raw bytes."""
    enc = st.sampled_from(["utf-8", "utf-8", "utf-8", "utf-8", "latin-1", "utf-16"])
    encoded = st.tuples(text, enc).map(lambda t: t[0].encode(t[1], errors="replace"))
    return st.one_of(encoded, encoded, encoded, RAW_BYTES)


JSON_SCALAR = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**20), 10**20),
    _FLOATS,
    st.text(max_size=8),
    st.sampled_from([10**400, -(10**400), 2**63, 0]),
)  # ints past float's range, int64's
JSON_VALUE = st.recursive(
    JSON_SCALAR,
    lambda c: st.one_of(st.lists(c, max_size=5), st.dictionaries(st.text(max_size=8), c, max_size=5)),
    max_leaves=20,
)


def matrix(rows: int, cols: int, cell=None) -> st.SearchStrategy:
    """Nested lists rows x cols (sometimes ragged or flat) of numbers or JSON junk."""
    cell = cell or st.one_of(st.floats(-2000, 2000), st.integers(-5, 2000), _FLOATS, JSON_SCALAR)
    exact = st.lists(st.lists(cell, min_size=cols, max_size=cols), min_size=rows, max_size=rows)
    ragged = st.lists(st.lists(cell, max_size=cols + 1), max_size=rows + 1)
    flat = st.lists(cell, min_size=rows * cols, max_size=rows * cols)
    return st.one_of(exact, exact, ragged, flat)


def dumps(value) -> str:
    """JSON text of `value` (nan and inf written as JavaScript does, which Python's json reads back)."""
    return json.dumps(value)


def mutated(base: st.SearchStrategy, junk: dict) -> st.SearchStrategy:
    """A well-formed dict of `base` with a few of its keys replaced by (or added from) `junk`'s values,
    or deleted: one bad field in an otherwise good document, which reaches the checks past the first."""

    def apply(t):
        d, changes, drops = t
        d = dict(d)
        d.update(changes)
        for k in drops:
            d.pop(k, None)
        return d

    keys = sorted(junk)
    return st.tuples(
        base,
        st.fixed_dictionaries({}, optional=junk),
        st.lists(st.sampled_from(keys), max_size=2) if keys else st.just([]),
    ).map(apply)
