"""Helpers for the fault suite: run the real CLI as a subprocess, check its one-line error, checksum files.

Shared by every test module in tests/faults/:

- `run_cli(*args, quiet=True, inject=None, env=None, cwd=None, timeout=300) -> CliRun`: `python -m occlusar
  -q ARGS` in a fresh process (stdout/stderr captured, progress bars off). `-q` keeps warnings and errors
  on stderr and drops the progress messages (INFO) that a normal run also writes there, so that "one
  line" means one line; `quiet=False` runs without it. `inject` is Python source run in that process
  before the CLI starts, to simulate a fault that cannot be made with files (a full disk: patch a writer
  to raise `OSError(ENOSPC)`); the command line is then `python -c <inject + main()>`.
- `CliRun.problems()`: the stderr lines that are neither blank nor an `ALLOWED_WARNINGS` line.
- `assert_one_line_error(run, code, *phrases) -> str`: exit code `code`, no traceback, exactly one
  remaining stderr line, starting with "error: " and containing every phrase (case-sensitive); returns it.
  With OCCLUSAR_FAULTS_LOG=FILE set, every checked case is appended to FILE as one JSON line.
- `checksums(*roots) -> dict`: sha256 of every file under the given files/folders (path -> digest), and
  `assert_unchanged(before, *roots, may_add=WORKSPACE_RECORDS)`: the same files with the same contents
  afterwards; new files only where a pattern of `may_add` (fnmatch on the path relative to its root)
  allows (by default a workspace's manifest and lock files, `ws/...`).
- Session fixtures, made once: `tiny_scene` (a 64x48, 4-frame video with its poses, intrinsics, a scene
  mesh workspace and a virtual OBJ; see `TinyScene`), and `photo_sets` (noise photos that share no
  features, and a workspace that ran reconstruct on one set: "a workspace of other photos").
  `sfm_workspace` (a sparse model of 8 photos of data/sample_scene and a 6-frame clip of its video:
  what `track` needs, in about 20 s). Copy from them (`tiny_scene.copy_to(tmp_path)`) before a case
  that might write.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from fnmatch import fnmatch
from pathlib import Path

import numpy as np
import pytest

# Warnings a failing command may print before its error line; each names its reason, so none hides
# an unexpected message. Matched against the whole line.
ALLOWED_WARNINGS = [
    re.compile(r"skipping \S+: (corrupt|not an image|unreadable)\b.*"),  # reconstruct's image import
    re.compile(r"\d+ photos share no verified matches with any other: .*"),  # reconstruct, before "nothing ..."
    re.compile(r"skipped \d+ unusable frames: .*"),  # fuse's reader, before "only n of m frames ..."
    re.compile(r"virtual object \S+: (material library|texture) \S+ not found, drawn .*"),
    re.compile(r"scene mesh \S+ has no appearance \(no texture, no vertex colours\): moving occluders are off .*"),
]


@dataclass
class CliRun:
    """One finished `occlusar` process."""

    args: list[str]
    returncode: int
    stdout: str
    stderr: str

    def problems(self) -> list[str]:
        """Non-blank stderr lines that are not an allowed warning."""
        return [
            ln
            for ln in self.stderr.splitlines()
            if ln.strip() and not any(p.fullmatch(ln.strip()) for p in ALLOWED_WARNINGS)
        ]

    def __str__(self) -> str:
        return f"occlusar {' '.join(self.args)} -> {self.returncode}\n--- stderr:\n{self.stderr}"


def run_cli(
    *args, quiet: bool = True, inject: str | None = None, env: dict | None = None, cwd=None, timeout: float = 300
) -> CliRun:
    """Run `python -m occlusar [-q] ARGS` (or, with `inject`, that code then the CLI) in a new process."""
    args = (["-q"] if quiet else []) + [str(a) for a in args]
    full_env = dict(os.environ)
    full_env.update({"PYOPENGL_PLATFORM": "egl", "OCCLUSAR_PROGRESS": "0", **(env or {})})
    if inject is None:
        cmd = [sys.executable, "-m", "occlusar", *args]
    else:
        code = inject + "\nimport sys\nfrom occlusar.cli import main\nmain(sys.argv[1:])\n"
        cmd = [sys.executable, "-c", code, *args]
    p = subprocess.run(cmd, capture_output=True, text=True, env=full_env, cwd=cwd, timeout=timeout)
    return CliRun(args, p.returncode, p.stdout, p.stderr)


def assert_one_line_error(run: CliRun, code: int, *phrases: str) -> str:
    """The run exited with `code` and printed exactly one problem line, "error: ..." with every phrase."""
    assert "Traceback" not in run.stderr, str(run)
    assert run.returncode == code, str(run)
    lines = run.problems()
    assert len(lines) == 1, str(run)
    (line,) = lines
    assert line.startswith("error: "), str(run)
    for phrase in phrases:
        assert phrase in line, f"{phrase!r} not in {line!r}"
    assert "interrupted" not in line
    _log_case(run, line)
    return line


def _log_case(run: CliRun, line: str) -> None:
    """With OCCLUSAR_FAULTS_LOG=FILE, append {test, command, exit code, line} as JSON (the cases table)."""
    path = os.environ.get("OCCLUSAR_FAULTS_LOG")
    if path:
        test = os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]
        cmd = next((a for a in run.args if not a.startswith("-")), "")
        with open(path, "a") as f:
            f.write(json.dumps({"test": test, "command": cmd, "code": run.returncode, "line": line}) + "\n")


def checksums(*roots) -> dict[str, str]:
    """sha256 of every file under each root (a file or a folder), keyed by absolute path."""
    out = {}
    for root in map(Path, roots):
        files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file()) if root.exists() else []
        for f in files:
            out[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


# What a command may add to a workspace even when it fails: the manifest (a "failed" stage record) and
# its lock files. Relative to a root that holds the workspace as `ws/` (see TinyScene).
WORKSPACE_RECORDS = ("ws/manifest.json", "ws/.manifest.lock", "ws/.lock")


def assert_unchanged(before: dict[str, str], *roots, may_add: tuple[str, ...] = WORKSPACE_RECORDS) -> None:
    """Every file of `before` is still there, unchanged; a new file only where `may_add` allows it."""
    after = checksums(*roots)
    changed = [p for p, h in before.items() if after.get(p) != h]
    assert not changed, f"changed or removed: {changed}"
    added = [
        p
        for p in after
        if p not in before and not any(fnmatch(os.path.relpath(p, r), pat) for r in map(str, roots) for pat in may_add)
    ]
    assert not added, f"new files: {added}"


# ---------------------------------------------------------------------------------------------- fixtures

W, H, N = 64, 48, 4


@dataclass
class TinyScene:
    """Inputs for composite: `video` (N frames, W x H), `poses` (TUM, one per frame), `intrinsics` (JSON),
    `obj` (a box, with an MTL) and `ws` (a workspace holding only mesh/scene.ply)."""

    root: Path

    @property
    def video(self) -> Path:
        return self.root / "video.mp4"

    @property
    def poses(self) -> Path:
        return self.root / "poses.txt"

    @property
    def intrinsics(self) -> Path:
        return self.root / "intr.json"

    @property
    def obj(self) -> Path:
        return self.root / "obj" / "box.obj"

    @property
    def ws(self) -> Path:
        return self.root / "ws"

    def copy_to(self, dst: Path) -> TinyScene:
        shutil.copytree(self.root, dst / "scene")
        return TinyScene(dst / "scene")

    def composite_args(self, out: Path, *extra) -> list:
        """`composite` on these inputs with the given poses and intrinsics, writing `out`."""
        return [
            "composite",
            self.video,
            "--virtual",
            self.obj,
            "-w",
            self.ws,
            "-o",
            out,
            "--poses-in",
            self.poses,
            "--intrinsics",
            self.intrinsics,
            *extra,
        ]


@pytest.fixture(scope="session")
def tiny_scene(tmp_path_factory) -> TinyScene:
    import trimesh

    from occlusar.geometry import cam_from_world_looking_at, invert, se3
    from occlusar.poses_io import write_tum
    from occlusar.video_io import VideoWriter

    root = tmp_path_factory.mktemp("tiny_scene")
    rng = np.random.default_rng(0)
    with VideoWriter(root / "video.mp4", 10.0, W, H) as vw:
        for _ in range(N):
            vw.write(rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
    cfws = [
        cam_from_world_looking_at([2.0 * np.sin(a), -2.0 * np.cos(a), 1.0], [0, 0, 0.3])
        for a in np.linspace(-0.3, 0.3, N)
    ]
    write_tum(root / "poses.txt", np.arange(N) / 10.0, [invert(c) for c in cfws])
    K = [[50.0, 0, W / 2], [0, 50.0, H / 2], [0, 0, 1]]
    (root / "intr.json").write_text(json.dumps({"K": K, "width": W, "height": H}))
    (root / "ws" / "mesh").mkdir(parents=True)
    floor = trimesh.creation.box((4, 4, 0.1), transform=se3(np.eye(3), [0, 0, -0.05]))
    floor.export(root / "ws" / "mesh" / "scene.ply")
    (root / "obj").mkdir()
    box = trimesh.creation.box((0.4, 0.4, 0.4), transform=se3(np.eye(3), [0, 0, 0.2]))
    box.visual.face_colors = [200, 60, 60, 255]
    box.export(root / "obj" / "box.obj")
    return TinyScene(root)


def noise_photo(path: Path, seed: int, size=(160, 120)) -> None:
    """A JPEG of blocky noise: SIFT finds features, but no two seeds share any."""
    from PIL import Image

    w, h = size
    img = np.random.default_rng(seed).integers(0, 255, (h // 2, w // 2, 3), dtype=np.uint8)
    Image.fromarray(img.repeat(2, 0).repeat(2, 1)).save(path, quality=92)


@dataclass
class PhotoSets:
    """`a`: 3 noise photos + a truncated JPEG + a text file; `b`: 2 other noise photos;
    `ws_a`: a workspace in which `reconstruct a` ran (features done, mapping failed); `first_run` that
    run, `a_checksums_before` the checksums of `a` before it."""

    a: Path
    b: Path
    ws_a: Path
    first_run: CliRun
    a_checksums_before: dict


@pytest.fixture(scope="session")
def photo_sets(tmp_path_factory) -> PhotoSets:
    root = tmp_path_factory.mktemp("photo_sets")
    a, b = root / "a", root / "b"
    a.mkdir()
    b.mkdir()
    for i in range(3):
        noise_photo(a / f"{i}.jpg", i)
    (a / "broken.jpg").write_bytes((a / "0.jpg").read_bytes()[:500])
    (a / "notes.md").write_text("# notes")
    for i in range(2):
        noise_photo(b / f"{i}.jpg", 10 + i)
    before = checksums(a)
    first = run_cli("reconstruct", a, "-w", root / "ws_a")
    return PhotoSets(a, b, root / "ws_a", first, before)


SAMPLE = Path(__file__).resolve().parents[2] / "data" / "sample_scene"


@dataclass
class SfmWorkspace:
    """`ws`: a workspace with a sparse model only (`reconstruct --until sfm`) of 8 photos of the bundled
    sample scene, tracked once; `clip`: the first 6 frames of the sample's video (640x480), which track
    against it."""

    ws: Path
    clip: Path


@pytest.fixture(scope="session")
def sfm_workspace(tmp_path_factory) -> SfmWorkspace:
    from occlusar.video_io import VideoWriter, open_frames

    root = tmp_path_factory.mktemp("sfm_ws")
    (root / "photos").mkdir()
    for i in range(0, 16, 2):
        shutil.copy(SAMPLE / "photos" / f"photo_{i:03d}.jpg", root / "photos")
    run = run_cli("reconstruct", root / "photos", "-w", root / "ws", "--until", "sfm", "--max-features", "2000")
    assert run.returncode == 0, str(run)
    src = open_frames(SAMPLE / "video.mp4")
    with VideoWriter(root / "clip.mp4", src.fps, src.width, src.height) as w:
        for i, _, rgb in src.frames():
            if i >= 6:
                break
            w.write(rgb)
    # one good track first: it builds the tracking map in the workspace, so that the cases compare a
    # workspace in its settled state
    run = run_cli("track", root / "clip.mp4", "-w", root / "ws", "--poses", root / "clip_poses.txt")
    assert run.returncode == 0, str(run)
    return SfmWorkspace(root / "ws", root / "clip.mp4")


def coloured_copy(src: Path, dst: Path) -> Path:
    """`src` mesh written to `dst` with vertex colours, a grey ramp with height: an appearance for the
    moving-occluder pass to compare the frames with (the sample's true mesh has none, so `--moving auto`
    leaves the pass off, and one colour everywhere counts as none)."""
    import trimesh

    mesh = trimesh.load(src, process=False)
    z = np.asarray(mesh.vertices)[:, 2]
    grey = (64 + 128 * (z - z.min()) / max(float(np.ptp(z)), 1e-9)).astype(np.uint8)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.c_[grey, grey, grey, np.full_like(grey, 255)])
    dst.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(dst)
    return dst
