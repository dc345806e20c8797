"""`occlusar reconstruct VIDEO` on bad videos through the real CLI: one line, non-zero exit, and no workspace
left behind (the default one, ./occlusar_ws/<stem>, is made only for a video that gives keyframes)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.faults.conftest import assert_one_line_error, run_cli


def _texture(rng, w=200, h=150) -> np.ndarray:
    import cv2

    img = rng.integers(0, 255, (h // 6, w // 6, 3), dtype=np.uint8)
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_CUBIC)


def _write(path: Path, frames) -> Path:
    from occlusar.video_io import VideoWriter

    frames = list(frames)
    h, w = frames[0].shape[:2]
    with VideoWriter(path, 30, w, h) as vw:
        for f in frames:
            vw.write(f)
    return path


def _shifted(rng, n: int) -> list[np.ndarray]:
    """A camera turning on the spot, as the image sees it: the same picture shifted 1 px per frame."""
    big = _texture(rng, 260, 150)
    return [np.ascontiguousarray(big[:, i : i + 200]) for i in range(n)]


def _no_frames(path: Path) -> Path:
    import av

    c = av.open(str(path), "w")
    s = c.add_stream("libx264", rate=30)
    s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
    c.start_encoding()
    c.close()
    return path


CASES = [
    ("too short", lambda d, rng: _write(d / "short.mp4", _shifted(rng, 3)), ["short.mp4", "too short", "3 frames"]),
    (
        "no parallax",
        lambda d, rng: _write(d / "still.mp4", _shifted(rng, 40)),
        ["still.mp4", "no parallax", "barely moves"],
    ),
    (
        "corrupt",
        lambda d, rng: _bytes(d / "corrupt.mp4", bytes(rng.integers(0, 256, 5000, dtype=np.uint8))),
        ["corrupt.mp4"],
    ),
    ("no frames", lambda d, rng: _no_frames(d / "empty.mp4"), ["empty.mp4"]),
]


def _bytes(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_video_is_one_line_and_leaves_no_workspace(case, tmp_path, monkeypatch, capsys):
    """In this process (the CLI's own entry point; a subprocess per case costs its imports): exit 2, one line."""
    from occlusar.cli import main

    _, make, phrases = case
    video = make(tmp_path, np.random.default_rng(0))
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as ex:
        main(["-q", "reconstruct", str(video), "--until", "sfm"])  # no dense worker pool in the test process
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert ex.value.code == 2 and len(err) == 1 and err[0].startswith("error: "), err
    assert all(p in err[0] for p in phrases), err
    assert not (tmp_path / "occlusar_ws" / video.stem).exists()


def test_bad_video_keeps_an_existing_workspace(tmp_path):
    """A failing video run in a workspace that was there before removes nothing of it (the real CLI, a
    process of its own)."""
    ws = tmp_path / "ws"
    ws.mkdir()
    (ws / "notes.txt").write_text("mine")
    video = _write(tmp_path / "still.mp4", _shifted(np.random.default_rng(1), 40))
    run = run_cli("reconstruct", str(video), "-w", str(ws), cwd=tmp_path)
    assert_one_line_error(run, 2, "no parallax")
    assert (ws / "notes.txt").read_text() == "mine"
    assert not (ws / "keyframes").exists() and not (ws / "keyframes.json").exists()
