"""Broken videos through the reader and the real CLI: a video cut mid-stream, one corrupt packet, a zero-byte
file, a photo renamed .mp4, an MP4 cut before its index.

`composite` and `track` process the frames that decode (one warning with the count, exit 0), or stop
with one line (exit 2); a stopped run leaves no output, complete or partial, and the inputs unchanged.
The broken files are made here from the bundled sample video (tests/faults/broken_videos.py).
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.faults.broken_videos import (
    SAMPLE_VIDEO,
    clip,
    corrupt_packet,
    cut_mid_stream,
    empty,
    image_as_video,
    packet_spans,
)
from tests.faults.conftest import (
    SAMPLE,
    assert_one_line_error,
    assert_unchanged,
    checksums,
    coloured_copy,
    run_cli,
)

N = 12  # frames of the clip the broken copies are made from
DECODE_WARNING = re.compile(
    r"video (\S+): (\d+) of (\d+) frames could not be decoded \(corrupt or truncated "
    r"file\); used the (\d+) that decode"
)


@pytest.fixture(scope="module")
def videos(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("broken_videos")
    good = clip(SAMPLE_VIDEO, d / "good.mp4", N)
    index_last = d / "index_last.mp4"  # the sample as encoded: its index (moov) after the frames
    index_last.write_bytes(SAMPLE_VIDEO.read_bytes()[: SAMPLE_VIDEO.stat().st_size // 2])
    return {
        "good": good,
        "cut": cut_mid_stream(good, d / "cut.mp4"),
        "corrupt": corrupt_packet(good, d / "corrupt.mp4"),
        "empty": empty(d / "empty.mp4"),
        "image": image_as_video(d / "photo.mp4"),
        "index_last": index_last,
    }


# ---- the reader -----------------------------------------------------------------------------------------


def _read_all(path: Path, caplog) -> tuple[int, list[str]]:
    from occlusar.video_io import open_frames

    caplog.clear()
    src = open_frames(path)
    frames = list(src.frames())
    assert [i for i, _, _ in frames] == list(range(len(frames)))
    assert all(rgb.shape == (src.height, src.width, 3) for _, _, rgb in frames)
    return len(frames), [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]


def test_reader_keeps_the_frames_around_a_corrupt_packet(videos, caplog):
    n, warnings = _read_all(videos["corrupt"], caplog)
    assert N - 3 <= n < N  # the corrupt packet's frame, and at most the frames that refer to it
    assert len(warnings) == 1
    m = DECODE_WARNING.fullmatch(warnings[0])
    assert m and int(m.group(4)) == n and int(m.group(3)) == N, warnings


def test_reader_of_a_video_cut_mid_stream_gives_the_frames_before_the_cut(videos, caplog):
    n, warnings = _read_all(videos["cut"], caplog)
    assert 1 <= n <= N // 2 + 1
    assert len(warnings) == 1 and DECODE_WARNING.fullmatch(warnings[0]), warnings


def test_reader_of_a_good_clip_warns_nothing(videos, caplog):
    n, warnings = _read_all(videos["good"], caplog)
    assert n == N and warnings == []


@pytest.mark.parametrize(
    "name, phrase",
    [
        ("empty", "is an empty file (0 bytes)"),
        ("image", "is a single image (jpeg_pipe), not a video"),
        ("index_last", "cut short before its index"),
    ],
)
def test_reader_refuses_what_is_not_a_video(videos, name, phrase):
    from occlusar.errors import InputError
    from occlusar.video_io import open_frames

    with pytest.raises(InputError, match=re.escape(phrase)) as e:
        open_frames(videos[name])
    assert "\n" not in str(e.value)


def test_broken_copies_are_what_they_claim(videos):
    assert len(packet_spans(videos["good"])) == N
    assert videos["cut"].stat().st_size < videos["good"].stat().st_size
    assert videos["corrupt"].stat().st_size == videos["good"].stat().st_size
    assert videos["corrupt"].read_bytes() != videos["good"].read_bytes()


# ---- composite --------------------------------------------------------------------------------------------


@pytest.fixture
def scene(tmp_path) -> Path:
    """A workspace holding the sample's true mesh, its true poses and intrinsics for the first N frames, an OBJ."""
    root = tmp_path / "in"
    (root / "ws" / "mesh").mkdir(parents=True)
    shutil.copy(SAMPLE / "truth" / "scene.ply", root / "ws" / "mesh" / "scene.ply")
    lines = (SAMPLE / "truth" / "video_world_from_cam.txt").read_text().splitlines()[:N]
    (root / "poses.txt").write_text("\n".join(lines) + "\n")
    K = json.loads((SAMPLE / "truth" / "intrinsics.json").read_text())["video"]
    (root / "intr.json").write_text(json.dumps(K))
    shutil.copytree(SAMPLE / "virtual", root / "virtual")
    return root


def _composite(video: Path, root: Path, out: Path, *more):
    return run_cli(
        "composite",
        video,
        "--virtual",
        root / "virtual" / "object_front.obj",
        "-w",
        root / "ws",
        "-o",
        out / "o.mp4",
        "--masks",
        out / "masks",
        "--poses",
        out / "poses.txt",
        "--poses-in",
        root / "poses.txt",
        "--intrinsics",
        root / "intr.json",
        *more,
        quiet=False,
    )


def _decoded_warning(run) -> int:
    found = [DECODE_WARNING.search(ln) for ln in run.stderr.splitlines()]
    found = [m for m in found if m]
    assert len(found) == 1, str(run)
    return int(found[0].group(4))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["corrupt", "cut"])
def test_composite_of_a_damaged_video_uses_the_frames_that_decode(videos, scene, tmp_path, name):
    from occlusar.video_io import open_frames

    out = tmp_path / "out"
    before = checksums(videos[name])
    run = _composite(videos[name], scene, out)
    assert run.returncode == 0 and "Traceback" not in run.stderr, str(run)
    n = _decoded_warning(run)
    assert 1 <= n < N
    assert open_frames(out / "o.mp4").count == n
    assert sorted(p.name for p in (out / "masks").iterdir()) == [f"{i:06d}.png" for i in range(n)]
    assert len(np.loadtxt(out / "poses.txt", ndmin=2)) == n
    assert checksums(videos[name]) == before


@pytest.mark.slow
def test_composite_with_moving_occluders_of_a_cut_video_uses_the_frames_that_decode(videos, scene, tmp_path):
    coloured_copy(SAMPLE / "truth" / "scene.ply", scene / "ws" / "mesh" / "scene.ply")  # an appearance to compare
    out = tmp_path / "out"
    run = _composite(videos["cut"], scene, out, "--moving", "on", "--moving-masks", out / "moving")
    assert run.returncode == 0 and "Traceback" not in run.stderr, str(run)
    n = _decoded_warning(run)
    assert 1 <= n < N
    frames = [f"{i:06d}.png" for i in range(n)]
    assert sorted(p.name for p in (out / "masks").iterdir()) == frames
    assert sorted(p.name for p in (out / "moving").iterdir()) == frames  # one matte per decoded frame
    assert not [p for p in scene.rglob(".tmp-*")] + [p for p in out.rglob(".tmp-*")]


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, phrase",
    [
        ("empty", "is an empty file (0 bytes)"),
        ("image", "is a single image (jpeg_pipe), not a video"),
        ("index_last", "cut short before its index"),
    ],
)
def test_composite_of_what_is_not_a_video_is_one_line(videos, scene, tmp_path, name, phrase):
    out = tmp_path / "out"
    before = checksums(scene, videos[name])
    run = _composite(videos[name], scene, out)
    assert_one_line_error(run, 2, phrase, videos[name].name)
    assert_unchanged(before, scene, videos[name])
    assert not out.exists()


# ---- track --------------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", ["corrupt", "cut"])
def test_track_of_a_damaged_video_tracks_the_frames_that_decode(videos, sfm_workspace, tmp_path, name):
    poses = tmp_path / "p.txt"
    run = run_cli("track", videos[name], "-w", sfm_workspace.ws, "--poses", poses, quiet=False)
    assert run.returncode == 0 and "Traceback" not in run.stderr, str(run)
    n = _decoded_warning(run)
    rows = np.loadtxt(poses, ndmin=2)
    assert len(rows) == n and np.isfinite(rows[:, 1:]).all(axis=1).sum() >= n // 2


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, phrase", [("empty", "is an empty file (0 bytes)"), ("image", "is a single image (jpeg_pipe), not a video")]
)
def test_track_of_what_is_not_a_video_is_one_line(videos, sfm_workspace, tmp_path, name, phrase):
    poses = tmp_path / "p.txt"
    manifest = sfm_workspace.ws / "manifest.json"
    before = checksums(sfm_workspace.ws, videos[name])
    before.pop(str(manifest))
    run = run_cli("track", videos[name], "-w", sfm_workspace.ws, "--poses", poses)
    assert_one_line_error(run, 2, phrase)
    assert_unchanged(before, sfm_workspace.ws, videos[name], may_add=("manifest.json",))
    assert not poses.exists()
