"""Bad input through the real CLI, for every command: exit code, one stderr line, no traceback, no user
file changed (sha256 of every input and workspace file before and after).

Table cases are (id, arguments built from the case's folders, exit code, phrases the error line must
hold). Faults that files cannot make (a full disk, an unforeseen exception, Ctrl-C) are injected into the
CLI process (`run_cli(inject=...)`). Inputs are tiny (64x48 video of 4 frames, noise photos of 160x120);
fixtures are made once per session. Helpers: tests/faults/conftest.py.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.faults.conftest import (
    WORKSPACE_RECORDS,
    TinyScene,
    assert_one_line_error,
    assert_unchanged,
    checksums,
    noise_photo,
    run_cli,
)


def _obj(folder: Path, name: str, text: str | bytes) -> Path:
    p = folder / name
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return p


TRIANGLE = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"


def _bad_poses(s: TinyScene, d: Path, how: str) -> Path:
    lines = s.poses.read_text().splitlines()
    if how == "binary":
        return _obj(d, "poses.bin.txt", bytes(range(256)) * 8)
    if how == "zero quaternion":
        v = lines[1].split()
        lines[1] = " ".join(v[:4] + ["0", "0", "0", "0"])
    if how == "too few":
        lines = lines[:2]
    return _obj(d, f"poses_{how.replace(' ', '_')}.txt", "\n".join(lines) + "\n")


def _placement(d: Path, obj) -> Path:
    return _obj(d, "place.json", json.dumps(obj) if not isinstance(obj, bytes) else obj)


# (id, args(scene, d, out), exit code, phrases). `scene` is a private copy; `d` a folder for bad files.
COMPOSITE_CASES = [
    ("missing obj", lambda s, d, o: _with_obj(s, o, d / "missing.obj"), 2, ["missing.obj does not exist"]),
    (
        "garbage obj",
        lambda s, d, o: _with_obj(s, o, _obj(d, "junk.obj", b"garbage \x00\x01 not an obj\nv 1 2\n")),
        2,
        ["junk.obj"],
    ),
    (
        "obj face index out of range",
        lambda s, d, o: _with_obj(s, o, _obj(d, "oob.obj", TRIANGLE + "f 1 2 7\n")),
        2,
        ["oob.obj, line 4: face 'f 1 2 7' refers to v 7, but there are 3 v lines"],
    ),
    (
        "binary --poses-in",
        lambda s, d, o: _with_poses(s, o, _bad_poses(s, d, "binary")),
        2,
        ["poses.bin.txt is binary"],
    ),
    (
        "zero quaternion",
        lambda s, d, o: _with_poses(s, o, _bad_poses(s, d, "zero quaternion")),
        2,
        ["poses_zero_quaternion.txt:2: zero quaternion"],
    ),
    (
        "fewer poses than frames",
        lambda s, d, o: _with_poses(s, o, _bad_poses(s, d, "too few")),
        2,
        ["has 2 poses but the video has 4 frames"],
    ),
    (
        'placement "scale": "big"',
        lambda s, d, o: s.composite_args(o, "--placement", _placement(d, {"scale": "big"})),
        2,
        ["place.json: scale must be a number, got 'big'"],
    ),
    (
        "placement not JSON",
        lambda s, d, o: s.composite_args(o, "--placement", _placement(d, b"\x00\xffnot json")),
        2,
        ["place.json is not JSON"],
    ),
    (
        "unreadable video",
        lambda s, d, o: _with_video(s, o, _obj(d, "junk.mp4", b"\x00garbage" * 100)),
        2,
        ["cannot read video", "junk.mp4"],
    ),
    ("missing video", lambda s, d, o: _with_video(s, o, d / "nope.mp4"), 2, ["nope.mp4 does not exist"]),
    ("missing workspace", lambda s, d, o: _with_ws(s, o, d / "nows"), 2, ["nows does not exist"]),
    ("workspace without a mesh", lambda s, d, o: _with_ws(s, o, _empty_dir(d / "emptyws")), 2, ["no scene mesh"]),
    (
        "output under a regular file",
        lambda s, d, o: s.composite_args(_obj(d, "blocker", "x") / "o.mp4"),
        2,
        ["cannot write"],
    ),
    ("bad --intrinsics", lambda s, d, o: s.composite_args(o)[:-2] + ["--intrinsics", "500,x,1"], 2, ["intrinsics"]),
    (
        "--scale not a number",
        lambda s, d, o: s.composite_args(o, "--scale", "big"),
        2,
        ["--scale", "(see `occlusar composite --help`)"],
    ),
]


def _with_obj(s, out, obj):
    a = s.composite_args(out)
    a[a.index("--virtual") + 1] = obj
    return a


def _with_poses(s, out, poses):
    a = s.composite_args(out)
    a[a.index("--poses-in") + 1] = poses
    return a


def _with_video(s, out, video):
    a = s.composite_args(out)
    a[1] = video
    return a


def _with_ws(s, out, ws):
    a = s.composite_args(out)
    a[a.index("-w") + 1] = ws
    return a


def _empty_dir(p: Path) -> Path:
    p.mkdir()
    return p


@pytest.fixture
def case_dirs(tiny_scene, tmp_path):
    """(a private copy of the tiny scene, an empty folder for bad files, an output path not yet made)."""
    s = tiny_scene.copy_to(tmp_path)
    d = tmp_path / "bad"
    d.mkdir()
    return s, d, tmp_path / "out" / "o.mp4"


@pytest.mark.parametrize("name, build, code, phrases", COMPOSITE_CASES, ids=[c[0] for c in COMPOSITE_CASES])
def test_composite_bad_input(case_dirs, name, build, code, phrases):
    s, d, out = case_dirs
    args = build(s, d, out)
    before = checksums(s.root, d)
    run = run_cli(*args)
    assert_one_line_error(run, code, *phrases)
    assert_unchanged(before, s.root, d)
    assert not checksums(out.parent)  # no output file, complete or partial


ENOSPC = """
import errno
import occlusar.video_io as _v
_write = _v.VideoWriter.write
def _full(self, rgb):
    if self.frames_written >= 2:
        raise OSError(errno.ENOSPC, "No space left on device")
    _write(self, rgb)
_v.VideoWriter.write = _full
"""


def _raising(exc: str) -> str:
    """Injected code: reading the --placement file raises `exc` (an error no input check foresaw)."""
    return f"""
import errno, click
import occlusar.render.virtual as _v
def _boom(*a, **k):
    raise {exc}
_v.read_placement_json = _boom
"""


def _placed(s: TinyScene, out: Path) -> list:
    """composite_args with a valid --placement (the injection point of `_raising`)."""
    (s.root / "place.json").write_text("{}")
    return s.composite_args(out, "--placement", s.root / "place.json")


def test_disk_full_is_one_line_naming_the_output(case_dirs):
    s, d, out = case_dirs
    before = checksums(s.root)
    run = run_cli(*s.composite_args(out), inject=ENOSPC)
    assert_one_line_error(run, 1, "no space left on device", str(out))
    assert_unchanged(before, s.root, may_add=WORKSPACE_RECORDS)  # a failed-stage record, caches
    assert not out.exists() and not [p for p in out.parent.glob("*") if p.suffix == ".mp4"]


@pytest.mark.parametrize(
    "exc, line",
    [
        (
            "RuntimeError('boom\\nsecond line')",
            "error: unexpected RuntimeError: boom second line (rerun with -v for the traceback)",
        ),
        # click's own main() turns EOFError into Abort: it must not read as an interruption
        (
            "EOFError('Ran out of input')",
            "error: unexpected EOFError: Ran out of input (rerun with -v for the traceback)",
        ),
    ],
    ids=["RuntimeError", "EOFError"],
)
def test_unexpected_exception_is_one_line_and_not_interrupted(case_dirs, exc, line):
    s, d, out = case_dirs
    before = checksums(s.root)
    run = run_cli(*_placed(s, out), inject=_raising(exc))
    assert assert_one_line_error(run, 1) == line
    assert_unchanged(before, s.root, may_add=(*WORKSPACE_RECORDS, "place.json"))
    verbose = run_cli("-v", *_placed(s, out), quiet=False, inject=_raising(exc))
    assert verbose.returncode == 1 and "Traceback (most recent call last)" in verbose.stderr
    assert verbose.stderr.strip().splitlines()[-1] == line


@pytest.mark.parametrize(
    "exc, code, line",
    [
        (
            "OSError(errno.ENOSPC, 'No space left on device', '/data/ws/depth/a.npy')",
            1,
            "error: no space left on device: /data/ws/depth/a.npy",
        ),
        (
            "PermissionError(errno.EACCES, 'Permission denied', '/data/ws/mesh')",
            1,
            "error: Permission denied: /data/ws/mesh",
        ),
        ("click.exceptions.Abort()", 1, "error: aborted"),  # an Abort that no Ctrl-C caused
    ],
    ids=["ENOSPC with a path", "EACCES", "Abort without Ctrl-C"],
)
def test_os_errors_and_abort_are_one_line(case_dirs, exc, code, line):
    s, d, out = case_dirs
    run = run_cli(*_placed(s, out), inject=_raising(exc))
    assert assert_one_line_error(run, code) == line


def test_error_line_is_last_at_normal_verbosity(case_dirs):
    """Without -q progress messages come first; the error is still one "error:" line, the last."""
    s, d, out = case_dirs
    run = run_cli(*_with_poses(s, out, _bad_poses(s, d, "zero quaternion")), quiet=False)
    lines = [ln for ln in run.stderr.splitlines() if ln.strip()]
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert lines[-1].startswith("error: ") and "zero quaternion" in lines[-1]
    assert sum(ln.startswith("error: ") for ln in lines) == 1


def test_ctrl_c_is_interrupted(case_dirs):
    """A real SIGINT while the command runs: "interrupted", exit 130."""
    s, d, out = case_dirs
    code = (
        "import sys, time\nimport occlusar.render.virtual as _v\n"
        "def _slow(*a, **k):\n    print('READY', file=sys.stderr, flush=True)\n    time.sleep(60)\n"
        "_v.read_placement_json = _slow\nfrom occlusar.cli import main\nmain(sys.argv[1:])\n"
    )
    # A shell starting a job in the background (CI runners may) sets SIGINT to "ignore", which children
    # inherit and Python then keeps: restore the default, as in a terminal, so that Ctrl-C reaches occlusar.
    p = subprocess.Popen(
        [sys.executable, "-c", code, *map(str, _placed(s, out))],
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYOPENGL_PLATFORM": "egl"},
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        assert p.stderr.readline().strip() == "READY"
        p.send_signal(signal.SIGINT)
        err = p.stderr.read()
        assert p.wait(timeout=30) == 130, err
    finally:
        p.kill()
    assert "Traceback" not in err
    assert [ln for ln in err.splitlines() if ln.strip()] == ["interrupted; finished stages are kept, rerun to resume"]


@pytest.mark.parametrize(
    "what, obj_text, mtl_text, warning",
    [
        (
            "missing .mtl",
            "mtllib gone.mtl\nusemtl red\n" + TRIANGLE + "f 1 2 3\n",
            None,
            "virtual object thing.obj: material library gone.mtl not found, drawn grey",
        ),
        (
            "missing texture",
            "mtllib thing.mtl\nusemtl red\n" + TRIANGLE + "vt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n",
            "newmtl red\nKd 0.8 0.2 0.2\nmap_Kd wood.png\n",
            "virtual object thing.obj: texture wood.png not found, drawn in the material's plain colour",
        ),
    ],
    ids=["missing mtl", "missing texture"],
)
def test_missing_material_is_drawn_with_one_warning(case_dirs, what, obj_text, mtl_text, warning):
    s, d, out = case_dirs
    obj = _obj(
        d,
        "thing.obj",
        obj_text.replace("v 0 0 0", "v -0.3 0 0.1").replace("v 1 0 0", "v 0.3 0 0.1").replace("v 0 1 0", "v 0 0 0.5"),
    )
    if mtl_text:
        _obj(d, "thing.mtl", mtl_text)
    before = checksums(d)
    # the tiny scene's mesh has no appearance: moving occluders off, so the material warning is the only line
    run = run_cli(*_with_obj(s, out, obj), "--moving", "off")
    assert run.returncode == 0, str(run)
    assert [ln for ln in run.stderr.splitlines() if ln.strip()] == [warning]
    assert out.is_file()
    assert_unchanged(before, d)


RECONSTRUCT_CASES = [
    ("missing folder", lambda d: [d / "nope"], 2, ["does not exist"]),
    ("empty folder", lambda d: [_empty_dir(d / "empty")], 2, ["is empty"]),
    ("no readable image", lambda d: [_folder(d / "text", {"a.jpg": b"not a jpeg"})], 2, ["no readable images"]),
    ("a single photo", lambda d: [_photos(d / "one", 1)], 2, ["only one readable image"]),
    (
        "--intrinsics binary file",
        lambda d: [_photos(d / "two", 2), "--intrinsics", _obj(d, "K.json", b"\x00\xffK")],
        2,
        ["--intrinsics", "K.json: cannot read"],
    ),
    (
        "--intrinsics not numbers",
        lambda d: [_photos(d / "two", 2), "--intrinsics", "1,2,x"],
        2,
        ["--intrinsics '1,2,x': not numbers and not a file"],
    ),
    (
        "--max-image-size not a number",
        lambda d: [_photos(d / "two", 2), "--max-image-size", "huge"],
        2,
        ["--max-image-size", "(see `occlusar reconstruct --help`)"],
    ),
]


def _folder(p: Path, files: dict) -> Path:
    p.mkdir()
    for k, v in files.items():
        (p / k).write_bytes(v)
    return p


def _photos(p: Path, n: int) -> Path:
    p.mkdir()
    for i in range(n):
        noise_photo(p / f"{i}.jpg", 20 + i)
    return p


@pytest.mark.parametrize("name, build, code, phrases", RECONSTRUCT_CASES, ids=[c[0] for c in RECONSTRUCT_CASES])
def test_reconstruct_bad_input(tmp_path, name, build, code, phrases):
    d = tmp_path / "in"
    d.mkdir()
    args = build(d)
    before = checksums(d)
    run = run_cli("reconstruct", *args, "-w", tmp_path / "ws")
    assert_one_line_error(run, code, *phrases)
    assert_unchanged(before, d)


def test_reconstruct_corrupt_photo_among_unrelated_photos(photo_sets):
    """Photos that share nothing (plus a truncated JPEG and a text file): stage failed, one line, exit 3."""
    run = photo_sets.first_run
    assert_one_line_error(run, 3, "nothing could be reconstructed")
    assert "skipping broken.jpg: corrupt" in run.stderr and "skipping notes.md: not an image" in run.stderr
    assert photo_sets.a_checksums_before == checksums(photo_sets.a)


def test_reconstruct_into_a_workspace_of_other_photos(photo_sets, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(photo_sets.ws_a, ws)
    before = checksums(ws, photo_sets.b)
    run = run_cli("reconstruct", photo_sets.b, "-w", ws)
    assert_one_line_error(run, 2, "belongs to another photos set")
    assert_unchanged(before, ws, photo_sets.b)


def test_reconstruct_workspace_is_a_regular_file(tmp_path):
    photos = _photos(tmp_path / "p", 2)
    blocker = tmp_path / "ws"
    blocker.write_text("my notes")
    before = checksums(photos, blocker)
    run = run_cli("reconstruct", photos, "-w", blocker)
    assert str(blocker) in assert_one_line_error(run, run.returncode)
    assert run.returncode != 0
    assert_unchanged(before, photos, blocker)


def test_track_bad_input(tiny_scene, tmp_path):
    s = tiny_scene.copy_to(tmp_path)
    before = checksums(s.root)
    poses = tmp_path / "p.txt"
    assert_one_line_error(run_cli("track", s.video, "-w", tmp_path / "nows", "--poses", poses), 2, "does not exist")
    assert_one_line_error(run_cli("track", s.video, "-w", s.ws, "--poses", poses), 2, "no reconstruction")
    assert_one_line_error(
        run_cli("track", s.video, "-w", s.ws, "--poses", poses, "--intrinsics", "500,500,x,1"), 2, "--intrinsics"
    )
    assert_one_line_error(run_cli("track", s.video, "-w", s.ws), 2, "--poses")
    assert_unchanged(before, s.root)
    assert not poses.exists()


def _tum_rgbd(root: Path, depth_bytes: bytes | None = None) -> Path:
    """A 2-frame TUM RGB-D folder of 32x24 images; `depth_bytes` replaces the second depth PNG."""
    import cv2
    import numpy as np

    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    for i in range(2):
        cv2.imwrite(str(root / "rgb" / f"{i}.png"), np.full((24, 32, 3), 100, np.uint8))
        cv2.imwrite(str(root / "depth" / f"{i}.png"), np.full((24, 32), 5000, np.uint16))
    if depth_bytes is not None:
        (root / "depth" / "1.png").write_bytes(depth_bytes)
    (root / "rgb.txt").write_text("0.0 rgb/0.png\n0.1 rgb/1.png\n")
    (root / "depth.txt").write_text("0.0 depth/0.png\n0.1 depth/1.png\n")
    return root


FUSE_CASES = [
    ("missing folder", lambda d: [d / "nope"], 2, ["is not a folder"]),
    ("no depth.txt", lambda d: [_folder(d / "rgbd", {"rgb.txt": b"0.0 rgb/a.png\n"})], 2, ["depth.txt is missing"]),
    ("bad --intrinsics", lambda d: [_tum_rgbd(d / "rgbd"), "--intrinsics", "1,2"], 2, ["fx,fy,cx,cy"]),
    # the unreadable frame is skipped with a warning naming it; one frame left cannot make a trajectory
    (
        "corrupt depth image",
        lambda d: [_tum_rgbd(d / "rgbd", b"\x89PNG garbage"), "--intrinsics", "25,25,16,12"],
        3,
        ["only 1 of 2 frames could be tracked"],
    ),
]


@pytest.mark.parametrize("name, build, code, phrases", FUSE_CASES, ids=[c[0] for c in FUSE_CASES])
def test_fuse_bad_input(tmp_path, name, build, code, phrases):
    d = tmp_path / "in"
    d.mkdir()
    args = build(d)
    before = checksums(d)
    assert_one_line_error(run_cli("fuse", *args, "-w", tmp_path / "ws"), code, *phrases)
    assert_unchanged(before, d)


def test_synth_bad_input(tmp_path):
    assert_one_line_error(
        run_cli("synth", tmp_path / "s", "--photo-size", "big"), 2, "WxH", "(see `occlusar synth --help`)"
    )
    assert not (tmp_path / "s").exists()
    blocker = tmp_path / "file"
    blocker.write_text("keep me")
    run = run_cli("synth", blocker, "--photos", "2", "--frames", "2")
    assert assert_one_line_error(run, 1) == f"error: {blocker} is a file, not a folder"
    assert blocker.read_text() == "keep me"


BATCH_CASES = [
    ("missing jobs file", None, 2, ["cannot read jobs file"]),
    ("not YAML", "jobs: [1, 2\n  : : :", 2, ["is not valid YAML"]),
    ("binary jobs file", b"\x00\xff\xfe binary", 2, ["jobs.yaml"]),
    ("no jobs", "out: x\n", 2, ["needs a non-empty list `jobs:`"]),
    ("job without kind", "jobs:\n  - name: x\n", 2, ["job 1 needs at least `name` and `kind`"]),
    ("unknown key", "jobs:\n  - {name: x, kind: synthetic, colour: red}\n", 2, ["unknown keys ['colour']"]),
    ("duplicate name", "jobs:\n  - {name: x, kind: synthetic}\n  - {name: x, kind: synthetic}\n", 2, ["appears twice"]),
]


@pytest.mark.parametrize("name, content, code, phrases", BATCH_CASES, ids=[c[0] for c in BATCH_CASES])
def test_batch_bad_input(tmp_path, name, content, code, phrases):
    jobs = tmp_path / "jobs.yaml"
    if content is not None:
        jobs.write_bytes(content if isinstance(content, bytes) else content.encode())
    before = checksums(tmp_path)
    assert_one_line_error(run_cli("batch", jobs, "--out", tmp_path / "out"), code, *phrases)
    assert_unchanged(before, tmp_path)


def test_bench_bad_input(tmp_path):
    run = run_cli("bench", "--out", tmp_path / "b", "--only", "nosuchset")
    assert_one_line_error(run, 2, "--only nosuchset: no such dataset", "synthetic")
    assert not (tmp_path / "b").exists()
    blocker = tmp_path / "file"
    blocker.write_text("keep me")
    run = run_cli("bench", "--out", blocker, "--only", "synthetic")
    assert assert_one_line_error(run, 1) == f"error: {blocker} is a file, not a folder"
    assert blocker.read_text() == "keep me"


def test_unknown_command_and_option_are_one_line():
    assert_one_line_error(run_cli("frobnicate"), 2, "No such command 'frobnicate'")
    assert_one_line_error(run_cli("composite", "--bogus"), 2, "--bogus", "(see `occlusar composite --help`)")


def test_no_command_shows_the_help():
    run = run_cli(quiet=False)
    assert run.returncode == 2 and "error:" not in run.stderr
    assert (run.stdout + run.stderr).startswith("Usage: occlusar [OPTIONS] COMMAND")


def _frames(folder: Path, sizes: list[tuple[int, int]]) -> Path:
    import cv2
    import numpy as np

    folder.mkdir()
    for i, (w, h) in enumerate(sizes):
        cv2.imwrite(str(folder / f"{i:06d}.png"), np.full((h, w, 3), 80, np.uint8))
    return folder


TRACK_VIDEO_CASES = [
    (
        "unreadable video",
        lambda d, t: [_obj(d, "junk.mp4", b"\x00garbage" * 100)],
        2,
        ["cannot read video", "junk.mp4"],
    ),
    ("missing video", lambda d, t: [d / "nope.mp4"], 2, ["nope.mp4 does not exist"]),
    ("empty frame folder", lambda d, t: [_empty_dir(d / "frames")], 2, ["no frames (png/jpg) in folder"]),
    (
        "frames of two sizes",
        lambda d, t: [_frames(d / "frames", [(64, 48), (32, 24)])],
        2,
        ["frame 1", "is 32x24, the first frame 64x48"],
    ),
    ("video of another scene", lambda d, t: [t.video], 3, ["0/4 frames tracked", "could be localised"]),
    ("--fps not a number", lambda d, t: [t.video, "--fps", "fast"], 2, ["--fps", "(see `occlusar track --help`)"]),
]


@pytest.mark.parametrize("name, build, code, phrases", TRACK_VIDEO_CASES, ids=[c[0] for c in TRACK_VIDEO_CASES])
def test_track_bad_video_with_a_reconstruction(sfm_workspace, tiny_scene, tmp_path, name, build, code, phrases):
    d = tmp_path / "in"
    d.mkdir()
    args = build(d, tiny_scene)
    poses = tmp_path / "p.txt"
    manifest = sfm_workspace.ws / "manifest.json"
    stages_before = json.loads(manifest.read_text())["stages"]
    tracking_before = stages_before.pop("tracking", None)
    before = checksums(sfm_workspace.ws, d, tiny_scene.root)
    before.pop(str(manifest))
    run = run_cli("track", *args, "-w", sfm_workspace.ws, "--poses", poses)
    assert_one_line_error(run, code, *phrases)
    assert_unchanged(before, sfm_workspace.ws, d, tiny_scene.root, may_add=("manifest.json",))
    # the manifest may only gain the failed tracking record; every other stage's record is untouched
    stages_after = json.loads(manifest.read_text())["stages"]
    tracking = stages_after.pop("tracking", None)
    assert stages_after == stages_before
    assert tracking == tracking_before or tracking["status"] == "failed"
    assert not poses.exists()


def test_track_poses_under_a_regular_file(sfm_workspace, tmp_path):
    blocker = tmp_path / "notes"
    blocker.write_text("keep me")
    run = run_cli("track", sfm_workspace.clip, "-w", sfm_workspace.ws, "--poses", blocker / "p.txt")
    assert "is a file, not a folder" in assert_one_line_error(run, run.returncode)
    assert run.returncode != 0 and blocker.read_text() == "keep me"


def test_fetch_bad_input(tmp_path):
    """No network needed: an unknown sample and a local --zip that is not one."""
    assert_one_line_error(run_cli("fetch", "nosuch"), 2, "'nosuch'", "(see `occlusar fetch --help`)")
    bad = _obj(tmp_path, "photos.zip", b"not a zip")
    before = checksums(tmp_path)
    run = run_cli("fetch", "gravillon", "--zip", bad, "--out", tmp_path / "photos")
    assert_one_line_error(run, 2, "photos.zip is not a readable zip file")
    assert_unchanged(before, tmp_path, may_add=())
