"""`occlusar composite` faults through the real CLI: outputs that are not the command's to replace, a
killed run's leftovers, a video of another scene, depth range, intrinsics that do not fit the video.

Every refusal: its exit code, exactly one stderr line, no traceback, and the user's files unchanged
(checksums before and after).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.faults.conftest import SAMPLE, assert_one_line_error, assert_unchanged, checksums, run_cli


def _dead_pid() -> int:
    """The id of a process that has exited (so its temporaries are stale)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _pngs(folder: Path, n: int, value: int = 7) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        cv2.imwrite(str(folder / f"{i:06d}.png"), np.full((4, 4), value, np.uint8))


@pytest.fixture
def case(tiny_scene, tmp_path):
    s = tiny_scene.copy_to(tmp_path)
    d = tmp_path / "user"
    d.mkdir()
    return s, d


# ---- outputs that are not the command's to replace ---------------------------------------------------


def _user_folder(d: Path) -> Path:
    f = d / "holiday"
    _pngs(f, 2)
    (f / "notes.txt").write_text("mine")
    return f


@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]])
def test_output_folder_with_other_files_is_refused_even_with_overwrite(case, overwrite):
    s, d = case
    out = _user_folder(d)
    before = checksums(s.root, d)
    run = run_cli(*s.composite_args(out, *overwrite))
    assert_one_line_error(run, 2, str(out), "did not write (notes.txt)")
    assert_unchanged(before, s.root, d)


@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]])
def test_masks_folder_with_other_files_is_refused_even_with_overwrite(case, overwrite):
    s, d = case
    masks = _user_folder(d)
    before = checksums(s.root, d)
    run = run_cli(*s.composite_args(d / "o.mp4", "--masks", masks, *overwrite))
    assert_one_line_error(run, 2, "masks folder", "did not write")
    assert_unchanged(before, s.root, d)
    assert not (d / "o.mp4").exists()


def test_folder_of_pngs_needs_overwrite_and_then_is_replaced(case):
    s, d = case
    masks = d / "masks"
    _pngs(masks, 9)  # PNG frames, but not written by this workspace's composite
    before = checksums(s.root, d)
    run = run_cli(*s.composite_args(d / "o.mp4", "--masks", masks))
    assert_one_line_error(run, 2, "already holds 9 PNG files", "--overwrite")
    assert_unchanged(before, s.root, d)
    run = run_cli(*s.composite_args(d / "o.mp4", "--masks", masks, "--overwrite"))
    assert run.returncode == 0, str(run)
    assert sorted(p.name for p in masks.iterdir()) == [f"{i:06d}.png" for i in range(4)]  # the 4 frames' masks


@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]])
def test_output_at_the_workspace_is_refused(case, overwrite):
    s, d = case
    before = checksums(s.root, d)
    run = run_cli(*s.composite_args(s.ws, *overwrite))
    assert_one_line_error(run, 2, "is the workspace")
    assert_unchanged(before, s.root, d)


def test_output_at_a_regular_file(case):
    s, d = case
    (d / "notes.txt").write_text("mine")
    (d / "film.mp4").write_bytes(b"my own video")
    before = checksums(s.root, d)
    # a non-video name is a frames folder: a file there is never replaced
    run = run_cli(*s.composite_args(d / "notes.txt", "--overwrite"))
    assert_one_line_error(run, 2, "notes.txt", "not a folder")
    run = run_cli(*s.composite_args(d / "film.mp4"))
    assert_one_line_error(run, 2, "film.mp4 exists", "--overwrite")
    run = run_cli(*s.composite_args(d / "o.mp4", "--poses", d / "notes.txt", "--overwrite"))
    assert_one_line_error(run, 2, "poses file", "not a TUM poses file")
    assert_unchanged(before, s.root, d)
    run = run_cli(*s.composite_args(d / "film.mp4", "--overwrite"))  # a video, replaced on request
    assert run.returncode == 0, str(run)
    assert (d / "film.mp4").read_bytes() != b"my own video" and (d / "notes.txt").read_text() == "mine"


def test_output_at_the_current_folder_or_an_input_is_refused(case):
    s, d = case
    (d / "notes.txt").write_text("mine")
    before = checksums(s.root, d)
    run = run_cli(*s.composite_args(Path("."), "--overwrite"), cwd=d)
    assert_one_line_error(run, 2, "current folder")
    run = run_cli(*s.composite_args(s.video, "--overwrite"))
    assert_one_line_error(run, 2, "an input of this command")
    assert_unchanged(before, s.root, d)


def test_rerun_replaces_its_own_outputs_without_overwrite(case):
    s, d = case
    args = s.composite_args(d / "o.mp4", "--masks", d / "m")
    assert run_cli(*args).returncode == 0
    run = run_cli(*args, "--depth-bias", "0.01")  # other options: a new run over its own outputs
    assert run.returncode == 0, str(run)


# ---- a killed run's leftovers --------------------------------------------------------------------------


def test_leftover_temporaries_of_a_dead_run_are_removed_and_nothing_else(case):
    s, d = case
    pid = _dead_pid()
    stale_masks = d / f".tmp-{pid}-0123abcd-m"
    _pngs(stale_masks, 5)
    stale_video = d / f".tmp-{pid}-89abcdef-o.mp4"
    stale_video.write_bytes(b"half a video")
    kept = [d / f".tmp-{pid}-fedcba98-m", d / ".tmp-notes", d / f".tmp-{os.getpid()}-01234567-m"]
    _pngs(kept[0], 1)
    (kept[0] / "mine.txt").write_text("not a mask")  # not only masks: not ours to remove
    kept[1].write_text("mine")
    _pngs(kept[2], 1)  # its writer (this test process) is alive
    run = run_cli(*s.composite_args(d / "o.mp4", "--masks", d / "m"))
    assert run.returncode == 0, str(run)
    assert not stale_masks.exists() and not stale_video.exists()
    assert all(k.exists() for k in kept)


def test_sigkill_mid_video_then_rerun_completes_and_leaves_nothing_behind(case, tmp_path):
    """A composite killed while frames are being written: a rerun completes, the temporaries are gone."""
    from occlusar.video_io import VideoWriter

    s, d = case
    n = 40
    long_video = tmp_path / "long.mp4"
    rng = np.random.default_rng(1)
    with VideoWriter(long_video, 10.0, 64, 48) as vw:
        for _ in range(n):
            vw.write(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    from occlusar.poses_io import read_tum, write_tum

    t, wfc = read_tum(s.poses)
    write_tum(tmp_path / "long_poses.txt", np.arange(n) / 10.0, [wfc[i % len(wfc)] for i in range(n)])
    args = [
        "composite",
        long_video,
        "--virtual",
        s.obj,
        "-w",
        s.ws,
        "-o",
        d / "o.mp4",
        "--masks",
        d / "m",
        "--compare",
        d / "c.mp4",
        "--poses-in",
        tmp_path / "long_poses.txt",
        "--intrinsics",
        s.intrinsics,
    ]
    slow = (
        "import time\nimport occlusar.composite.frames as _c\n_call = _c.FrameCompositor.__call__\n"
        "def _slow(self, *a):\n    time.sleep(0.05)\n    return _call(self, *a)\n"
        "_c.FrameCompositor.__call__ = _slow\nfrom occlusar.cli import main\nmain(sys.argv[1:])\n"
    )
    p = subprocess.Popen(
        [sys.executable, "-c", "import sys\n" + slow, *map(str, args)],
        env={**os.environ, "PYOPENGL_PLATFORM": "egl"},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and p.poll() is None:  # wait until masks are being written
            tmp = [q for q in d.glob(".tmp-*-m") if q.is_dir()]
            if tmp and len(list(tmp[0].iterdir())) >= 5:
                break
            time.sleep(0.02)
        assert p.poll() is None, "the composite ended before it could be killed"
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        p.kill()
    left = sorted(q.name for q in d.iterdir())
    assert any(name.startswith(".tmp-") for name in left) and "o.mp4" not in left and "m" not in left
    run = run_cli(*args)
    assert run.returncode == 0, str(run)
    assert sorted(q.name for q in d.iterdir()) == ["c.mp4", "m", "o.mp4"]  # the leftovers are gone
    assert len(list((d / "m").iterdir())) == n


# ---- a video of another scene, depth range, intrinsics ---------------------------------------------------


def _sample_args(sfm, video: Path, out: Path, *extra):
    """composite of the sample's objects against `sfm_workspace` (SfM only: drawn without occlusion)."""
    return [
        "composite",
        video,
        "-w",
        sfm.ws,
        "-o",
        out,
        "--virtual",
        SAMPLE / "virtual" / "object_behind.obj",
        "--virtual",
        SAMPLE / "virtual" / "object_front.obj",
        "--no-occlusion",
        *extra,
    ]


def test_video_of_another_scene_reports_the_tracked_count_and_fails(sfm_workspace, tiny_scene, tmp_path):
    before = checksums(tiny_scene.root)
    run = run_cli(*_sample_args(sfm_workspace, tiny_scene.video, tmp_path / "o.mp4", "--masks", tmp_path / "m"))
    line = assert_one_line_error(run, 3, "0/4 frames tracked")
    assert line.startswith("error: 0/4 frames tracked")  # the count first
    assert not (tmp_path / "o.mp4").exists() and not (tmp_path / "m").exists()
    assert not list(tmp_path.glob(".tmp-*"))
    assert_unchanged(before, tiny_scene.root)


def test_focal_mismatch_is_warned_with_the_fix_and_estimate_focal_is_accepted(sfm_workspace, tmp_path):
    """The sample's video has another focal length than its photos (0.78 vs 0.809 of the width)."""
    video = sfm_workspace.clip
    run = run_cli(*_sample_args(sfm_workspace, video, tmp_path / "a.mp4"), quiet=False)
    assert run.returncode == 0, str(run)
    assert "frames tracked" in run.stdout.splitlines()[1]  # the tracked count is the first row
    warn = [ln for ln in run.stderr.splitlines() if "focal length looks like" in ln]
    assert len(warn) == 1 and "--estimate-focal" in warn[0], run.stderr
    run = run_cli(*_sample_args(sfm_workspace, video, tmp_path / "b.mp4", "--estimate-focal"), quiet=False)
    assert run.returncode == 0, str(run)
    assert "focal length looks like" not in run.stderr and "focal length estimated" in run.stderr
    run = run_cli(
        *_sample_args(sfm_workspace, video, tmp_path / "c.mp4", "--intrinsics", "499.2,499.2,320,240"), quiet=False
    )
    assert run.returncode == 0 and "focal length looks like" not in run.stderr, str(run)


def _floor_pixels(s) -> list[np.ndarray]:
    """Per frame of the tiny scene: where its floor (the scene mesh) covers the image."""
    import trimesh

    from occlusar.camera import COLMAP, parse_intrinsics
    from occlusar.geometry import invert
    from occlusar.poses_io import read_tum
    from occlusar.view.offscreen import Renderer

    cam = parse_intrinsics(str(s.intrinsics), COLMAP)
    _, wfc = read_tum(s.poses)
    with Renderer(cam.width, cam.height) as r:
        r.add_mesh("floor", trimesh.load(s.ws / "mesh" / "scene.ply", process=False))
        return [r.render_depth(cam.K_colmap, invert(T), cam.width, cam.height) > 0 for T in wfc]


def test_object_scaled_by_1e12_behind_the_floor_stays_hidden(case):
    s, d = case
    # the box scaled by 1e12 about its origin and moved below the floor, 1e11 .. 5e11 down
    run = run_cli(*s.composite_args(d / "o.mp4", "--masks", d / "m", "--scale", "1e12", "--position", "0,0,-5e11"))
    assert run.returncode == 0, str(run)
    floor = _floor_pixels(s)
    masks = [cv2.imread(str(d / "m" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED) > 0 for i in range(len(floor))]
    assert all(f.sum() > 0.3 * f.size for f in floor)
    assert all(not m[f].any() for m, f in zip(masks, floor))  # never drawn over the real floor


def test_camera_inside_a_huge_object_report_matches_the_masks(case):
    s, d = case
    run = run_cli(*s.composite_args(d / "o.mp4", "--masks", d / "m", "--scale", "1000"), quiet=False)
    assert run.returncode == 0, str(run)
    masks = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted((d / "m").iterdir())]
    visible = sum(int(m.any()) for m in masks)
    row = [ln for ln in run.stdout.splitlines() if "frames with virtual pixels visible" in ln]
    assert len(row) == 1 and int(row[0].split()[-1]) == visible, run.stdout
    if visible == 0:
        assert "no virtual pixel is visible in any frame" in run.stderr
