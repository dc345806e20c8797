"""A smaller number of generated cases through the real command line (`occlusar.cli.main`, in this process):
`composite` on a tiny scene with a generated --intrinsics value, --poses-in file, --virtual OBJ or --at.

Each run exits 0 (and wrote its output) or 2 with exactly one line on stderr, "error: ...", no traceback;
the inputs are unchanged and a failed run leaves no output.
"""

from __future__ import annotations

import contextlib
import io
import shutil
from pathlib import Path

from hypothesis import given

from occlusar.cli import main
from tests.faults.conftest import CliRun, tiny_scene  # noqa: F401 - tiny_scene: the fixture
from tests.fuzz.conftest import digests, examples, fresh_dir
from tests.fuzz.strategies import lines_file, text_or_bytes
from tests.fuzz.test_fuzz_meshes import OBJ_TEXT
from tests.fuzz.test_fuzz_placement import AT_TEXT
from tests.fuzz.test_fuzz_text_parsers import INTRINSICS_TEXT, TUM_LINE


def run_main(args: list) -> tuple[int, str]:
    """(exit code, stderr) of `occlusar -q ARGS` run by the console entry point."""
    err = io.StringIO()
    code = 0
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            main(["-q", *map(str, args)])
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
    return code, err.getvalue()


def _case(tmp_path, scene):
    d = fresh_dir(tmp_path)
    root = d / "scene"
    shutil.copytree(scene.root, root)
    return root, d / "out.mp4"


def _args(root: Path, out: Path, **over) -> list:
    a = {
        "--virtual": root / "obj" / "box.obj",
        "-w": root / "ws",
        "-o": out,
        "--poses-in": root / "poses.txt",
        "--intrinsics": root / "intr.json",
        **over,
    }
    return ["composite", root / "video.mp4", *[x for kv in a.items() for x in kv]]


def _check(root: Path, out: Path, args: list, inputs_before: dict) -> None:
    code, err = run_main(args)
    assert "Traceback" not in err, err
    if code == 0:
        assert out.is_file(), err
    else:
        assert code == 2, f"exit {code}: {err}"
        problems = CliRun(args, code, "", err).problems()  # the fault suite's allowed warnings aside
        assert len(problems) == 1 and problems[0].startswith("error: "), err
        assert not out.exists()
    after = {k: v for k, v in digests(root).items() if not k.startswith("ws/")}
    assert after == inputs_before, "an input file changed"


def _inputs(root: Path) -> dict:
    return {k: v for k, v in digests(root).items() if not k.startswith("ws/")}


@examples(12, share=0.02)
@given(text=INTRINSICS_TEXT)
def test_composite_intrinsics_option(tmp_path, tiny_scene, text):  # noqa: F811
    root, out = _case(tmp_path, tiny_scene)
    _check(root, out, _args(root, out, **{"--intrinsics": text}), _inputs(root))


@examples(12, share=0.02)
@given(data=text_or_bytes(lines_file(TUM_LINE, 6)))
def test_composite_poses_file(tmp_path, tiny_scene, data):  # noqa: F811
    root, out = _case(tmp_path, tiny_scene)
    (root / "poses.txt").write_bytes(data)
    _check(root, out, _args(root, out), _inputs(root))


@examples(12, share=0.02)
@given(obj=text_or_bytes(OBJ_TEXT))
def test_composite_virtual_object(tmp_path, tiny_scene, obj):  # noqa: F811
    root, out = _case(tmp_path, tiny_scene)
    (root / "obj" / "box.obj").write_bytes(obj)
    _check(root, out, _args(root, out), _inputs(root))


@examples(12, share=0.02)
@given(at=AT_TEXT)
def test_composite_at_option(tmp_path, tiny_scene, at):  # noqa: F811
    root, out = _case(tmp_path, tiny_scene)
    _check(root, out, _args(root, out, **{"--at": at}), _inputs(root))
