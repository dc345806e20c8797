"""The first composite of a workspace (the decimated occluder not cached yet) draws what every later one
draws: the same occluder arrays, so the same frames, the light pass's shadows included."""

import json
from pathlib import Path

import cv2
import numpy as np
import trimesh

from occlusar.composite.occluder import load_occluder
from occlusar.workspace import Workspace

from .conftest import H, K, N, W, composite_args, run_cli

FACES = 300
"""The occluder's face budget: below the floor's faces, so it is decimated and cached."""
SCALE = 4


def _floor(path: Path) -> None:
    """A bumpy floor of 2 x 48 x 48 triangles in a float64 PLY, its coordinates not float32 values: the
    decimation keeps its corners, and their float32 rounding in the cache moves the scene's bounds enough to
    move float32 depths (its size picked for that: 1.0000007, not 1, as the last factor)."""
    g = np.linspace(-2.0, 2.0, 49) / 3.0 * 1.0000007
    x, y = np.meshgrid(g, g)
    z = 0.02 * np.sin(3 * x) * np.cos(2 * y) - 1e-3 / 3
    v = np.c_[x.ravel(), y.ravel(), z.ravel()]
    i = np.arange(48 * 49).reshape(48, 49)[:, :48].ravel()
    f = np.r_[np.c_[i, i + 1, i + 50], np.c_[i, i + 50, i + 49]]
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\nproperty double x\nproperty double y\n"
        f"property double z\nelement face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    rows = np.zeros(len(f), [("n", "u1"), ("v", "<i4", 3)])
    rows["n"], rows["v"] = 3, f
    path.write_bytes(header.encode() + v.astype("<f8").tobytes() + rows.tobytes())
    assert np.array_equal(trimesh.load(path, process=False).vertices, v)  # float64, as written


def test_a_freshly_cached_occluder_is_the_one_later_runs_read(tmp_path):
    """The miss's occluder has the hit's vertices (to the bit), faces and bounds."""
    ws = Workspace(tmp_path / "ws")
    _floor(ws.scene_ply)
    first, path, n = load_occluder(ws, None, FACES)
    assert n == 2 * 48 * 48 and len(first.faces) <= FACES
    assert ws.occluder_path(path, FACES).is_file()
    again, _, _ = load_occluder(ws, None, FACES)
    assert type(first) is type(again)
    for a, b in ((first.vertices, again.vertices), (first.faces, again.faces), (first.bounds, again.bounds)):
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and np.array_equal(a, b)


def test_the_first_composite_with_shadows_is_the_second_ones_to_the_byte(small_scene, tmp_path):
    """Two composites of a few frames (headlight, contact shadow on), the first decimating the occluder and
    caching it, the second reading the cache: frames and masks byte-identical."""
    import shutil

    # the small scene's poses, frames SCALE x larger (the first run's difference was a level in a few
    # tenths of a percent of the shadow's pixels: enough of them to show it)
    s = dict(small_scene, ws=tmp_path / "ws", frames=tmp_path / "frames", intr=tmp_path / "intr.json")
    shutil.copytree(small_scene["ws"], s["ws"])
    _floor(s["ws"] / "mesh" / "scene.ply")
    s["frames"].mkdir()
    rng = np.random.default_rng(1)
    for i in range(N):
        cv2.imwrite(str(s["frames"] / f"{i:06d}.png"), rng.integers(90, 110, (SCALE * H, SCALE * W, 3), np.uint8))
    s["intr"].write_text(
        json.dumps({"K": (K * [[SCALE], [SCALE], [1]]).tolist(), "width": SCALE * W, "height": SCALE * H})
    )
    outs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        args = composite_args(s, "--moving", "off", "--occluder-faces", FACES, "-o", out / "f", "--masks", out / "m")
        assert run_cli(*args) == 0
        outs.append(out)
    plates = sorted(s["frames"].glob("*.png"))
    darkened = 0
    for name in [p.name for p in plates]:
        for sub in ("f", "m"):
            a, b = (cv2.imread(str(o / sub / name), cv2.IMREAD_UNCHANGED) for o in outs)
            assert a is not None and np.array_equal(a, b), (sub, name)
        outside = cv2.imread(str(outs[0] / "m" / name), 0) == 0
        lower = cv2.imread(str(outs[0] / "f" / name)).astype(int) < cv2.imread(str(s["frames"] / name))
        darkened += int((lower.all(-1) & outside).sum())
    assert len(plates) == N and darkened > 20  # the contact shadow darkened the floor: its pixels were compared
