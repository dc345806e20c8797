"""Fuzzing OBJ and MTL files: virtual objects (`--virtual`, render.virtual.load_virtual) and the occluder
mesh (`--mesh`, composite.occluder.load_scene_mesh), from generated statements, not only random bytes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import example, given
from hypothesis import strategies as st

from occlusar.render.virtual import VirtualObject, load_virtual
from tests.fuzz.conftest import examples, fresh_dir, parse, untouched
from tests.fuzz.strategies import NUMBER_TEXT, TOKEN, text_or_bytes

COORD = st.one_of(st.floats(-10, 10).map(lambda v: f"{v:.4g}"), NUMBER_TEXT)
INDEX = st.one_of(st.integers(-6, 8).map(str), st.sampled_from(["0", "x", "", "1.5", "99999999999999999999"]))
CORNER = st.one_of(
    INDEX,
    st.tuples(INDEX, INDEX).map("/".join),
    st.tuples(INDEX, INDEX, INDEX).map("/".join),
    st.tuples(INDEX, INDEX).map(lambda t: f"{t[0]}//{t[1]}"),
)
MTL_NAMES = ["box.mtl", "missing.mtl", "a b.mtl", "../box.mtl", "/etc/hostname", ""]

OBJ_LINE = st.one_of(
    st.lists(COORD, min_size=3, max_size=3).map(lambda v: "v " + " ".join(v)),
    st.lists(COORD, min_size=3, max_size=3).map(lambda v: "v " + " ".join(v)),
    st.lists(COORD, min_size=0, max_size=7).map(lambda v: "v " + " ".join(v)),
    st.lists(COORD, min_size=2, max_size=3).map(lambda v: "vt " + " ".join(v)),
    st.lists(COORD, min_size=3, max_size=3).map(lambda v: "vn " + " ".join(v)),
    st.lists(CORNER, min_size=3, max_size=3).map(lambda c: "f " + " ".join(c)),
    st.lists(CORNER, min_size=0, max_size=6).map(lambda c: "f " + " ".join(c)),
    st.lists(INDEX, min_size=1, max_size=4).map(lambda c: st_kw("l", c)),
    st.sampled_from(MTL_NAMES).map(lambda n: f"mtllib {n}"),
    st.sampled_from(["red", "tex", "none", ""]).map(lambda n: f"usemtl {n}"),
    st.sampled_from(["o part", "g group", "s 1", "s off", "# comment", "", "\\", "f", "v", "vp 0.5"]),
    st.lists(TOKEN, max_size=4).map(" ".join),
)


def st_kw(kw: str, items) -> str:
    return f"{kw} " + " ".join(items)


# a box first, so that most cases have triangles and reach the later checks
BOX = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\nf 1 2 3\nf 1 3 4\nf 5 6 7\nf 5 7 8\n"
OBJ_TEXT = st.tuples(st.booleans(), st.lists(OBJ_LINE, max_size=14)).map(
    lambda t: (BOX if t[0] else "") + "\n".join(t[1]) + "\n"
)

MTL_LINE = st.one_of(
    st.sampled_from(["newmtl red", "newmtl tex", "newmtl", "illum 2", "d 0.5", "Ns 10", "# c", ""]),
    st.lists(COORD, min_size=0, max_size=4).map(lambda v: "Kd " + " ".join(v)),
    st.lists(COORD, min_size=0, max_size=4).map(lambda v: "Ka " + " ".join(v)),
    st.sampled_from(
        [
            "map_Kd tex.png",
            "map_Kd missing.png",
            "map_Kd -s 1 1 1 tex.png",
            "map_Kd",
            "bump tex.png",
            "map_Kd garbage.png",
            "map_Kd ../../etc/passwd",
            "map_Kd /",
        ]
    ),
    st.lists(TOKEN, max_size=4).map(" ".join),
)
MTL_TEXT = st.lists(MTL_LINE, max_size=10).map(lambda ls: "\n".join(ls) + "\n")


def _png() -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.full((4, 4, 3), 128, np.uint8))
    return buf.tobytes()


PNG = _png()


def _folder(tmp_path, obj: bytes, mtl: bytes | None) -> tuple[Path, Path]:
    d = fresh_dir(tmp_path)
    (d / "box.obj").write_bytes(obj)
    if mtl is not None:
        (d / "box.mtl").write_bytes(mtl)
    (d / "tex.png").write_bytes(PNG)
    (d / "garbage.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")
    return d, d / "box.obj"


@examples(400)
@given(obj=text_or_bytes(OBJ_TEXT), mtl=st.one_of(st.none(), text_or_bytes(MTL_TEXT)))
def test_virtual_object(tmp_path, obj, mtl):
    d, p = _folder(tmp_path, obj, mtl)
    with untouched(d):
        c = parse(load_virtual, p)
    if c.error is None:
        v = c.value
        assert isinstance(v, VirtualObject)
        bounds = np.asarray(v.scene.bounds, dtype=np.float64)
        assert bounds.shape == (2, 3) and np.all(np.isfinite(bounds))
        assert np.all(np.isfinite(v.corners_world()))
        assert np.all(np.isfinite(v.hull_world()))
    else:
        assert str(p) in c.error


def _occluder_mesh(path: Path):
    from occlusar.composite.occluder import load_scene_mesh

    return load_scene_mesh(None, path)


PLY_HEADER = (
    "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n"
    "element face {}\nproperty list uchar int vertex_indices\nend_header\n"
)
PLY_TEXT = st.tuples(
    st.integers(-1, 5),
    st.integers(-1, 3),
    st.lists(st.lists(COORD, min_size=3, max_size=3), max_size=5),
    st.lists(st.lists(INDEX, min_size=3, max_size=4), max_size=3),
).map(
    lambda t: (
        PLY_HEADER.format(t[0], t[1])
        + "".join(" ".join(v) + "\n" for v in t[2])
        + "".join(f"{len(f)} " + " ".join(f) + "\n" for f in t[3])
    )
)


@examples(300)
@given(
    data=st.one_of(
        text_or_bytes(OBJ_TEXT).map(lambda b: ("mesh.obj", b)),
        text_or_bytes(PLY_TEXT).map(lambda b: ("mesh.ply", b)),
        st.binary(max_size=200).map(lambda b: ("mesh.ply", b"ply\nformat binary_little_endian 1.0\n" + b)),
    )
)
@example(data=("mesh.ply", PLY_HEADER.format(1, 1).encode() + b"0 0 3.4028235677973366e+38\n3 0 0 0\n"))  # campaigns
@example(data=("mesh.ply", PLY_HEADER.format(1, 1).encode() + b"0 0 0\n3 0 0 1\n"))
def test_occluder_mesh(tmp_path, data):
    name, raw = data
    d = fresh_dir(tmp_path)
    p = d / name
    p.write_bytes(raw)
    with untouched(d):
        c = parse(_occluder_mesh, p)
    if c.error is None:
        mesh, path = c.value
        assert path == p and len(mesh.faces) > 0
        assert np.all(np.isfinite(mesh.vertices))
        assert mesh.faces.min() >= 0 and mesh.faces.max() < len(mesh.vertices)
    else:
        assert str(p) in c.error
