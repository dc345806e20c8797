"""Long videos with the tracker: peak memory, time per frame and lost frames of a short and a long composite.

    nice .venv/bin/python benchmarks/long_video.py [--frames 300 10000] [--work DIR]

The workspace: a sparse model of 8 photos of the bundled sample (`reconstruct --until sfm`; the tracking map
is built from it on first use) with the sample's true mesh as the scene mesh. The videos: the sample's 60
frames played forwards and backwards to each length (occlusar.bench.harness.ping_pong), so every
stretch of the long video is a stretch of the short one. Each length runs `occlusar composite` with the
tracker (no --poses-in) and prints peak RSS (VmHWM of the process), seconds per frame of the frame loop (the
summary's speed line; the command adds a fixed start-up), and the frames without a pose; then the long /
short ratios (the aim: within 1.15x, no more lost frames per frame). Timings need a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from occlusar.bench.harness import ping_pong

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_scene"


def workspace(work: Path) -> Path:
    """The sparse workspace (made once under `work`)."""
    from occlusar.bench.runner import run_cli

    ws = work / "ws"
    if not (ws / "mesh" / "scene.ply").is_file():
        photos = work / "photos"
        photos.mkdir(parents=True, exist_ok=True)
        for i in range(0, 16, 2):
            shutil.copy(SAMPLE / "photos" / f"photo_{i:03d}.jpg", photos)
        out = run_cli(
            ["reconstruct", str(photos), "-w", str(ws), "--until", "sfm", "--max-features", "2000"],
            work / "reconstruct.log",
        )
        if out.status != "ok":
            raise SystemExit(f"reconstruct failed: {out.error} (log: {out.log})")
        (ws / "mesh").mkdir(exist_ok=True)
        shutil.copy(SAMPLE / "truth" / "scene.ply", ws / "mesh" / "scene.ply")
    from occlusar.track.map import load_tracking_map
    from occlusar.workspace import Workspace

    load_tracking_map(Workspace(ws))  # built here, so that neither timed run builds it
    return ws


def video(work: Path, n: int) -> Path:
    """The sample's frames ping-ponged to n frames."""
    from occlusar.video_io import VideoWriter, open_frames

    path = work / f"video_{n}.mp4"
    if not path.exists():
        src = open_frames(SAMPLE / "video.mp4")
        frames = [rgb for _, _, rgb in src.frames()]
        with VideoWriter(path, src.fps, src.width, src.height) as w:
            for i in ping_pong(len(frames), n):
                w.write(frames[i])
    return path


def run(work: Path, ws: Path, n: int) -> dict:
    """`occlusar composite` with the tracker on the n-frame video: peak RSS, s per frame, lost frames."""
    from occlusar.bench.runner import run_cli
    from occlusar.poses_io import read_tum

    poses = work / f"poses_{n}.txt"
    args = [
        "composite",
        video(work, n),
        "-w",
        ws,
        "-o",
        work / f"out_{n}.mp4",
        "--poses",
        poses,
        "--force",
        "--overwrite",
    ]
    for obj in sorted((SAMPLE / "virtual").glob("*.obj")):
        args += ["--virtual", obj]
    out = run_cli([str(a) for a in args], work / f"composite_{n}.log")
    if out.status != "ok":
        raise SystemExit(f"composite on {n} frames failed: {out.error} (log: {out.log})")
    _, wfc = read_tum(poses)
    lost = int(np.isnan(wfc.reshape(len(wfc), -1)).any(axis=1).sum())
    # the frame loop's own seconds (the summary's speed line): the command's wall time adds a fixed start-up
    m = re.search(r"speed\s+[\d.]+ fps \(([\d.]+) s\)", Path(out.log).read_text())
    loop_s = float(m.group(1)) if m else float("nan")
    return {
        "frames": n,
        "peak_rss_mb": out.peak_rss_mb,
        "wall_s": out.wall_s,
        "loop_s": loop_s,
        "s_per_frame": loop_s / n,
        "lost": lost,
        "lost_per_1000": 1000 * lost / n,
        "command": out.cmd,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, nargs="+", default=[300, 10000])
    ap.add_argument("--work", type=Path, help="folder for the workspace, videos and outputs (default: a temporary one)")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="long_video_"))
    work.mkdir(parents=True, exist_ok=True)
    ws = workspace(work)
    rows = [run(work, ws, n) for n in args.frames]
    for r in rows:
        print(
            f"{r['frames']:6d} frames: peak RSS {r['peak_rss_mb']:.0f} MiB, {1000 * r['s_per_frame']:.0f} ms a frame "
            f"(frame loop {r['loop_s']:.0f} s, command {r['wall_s']:.0f} s), {r['lost']} frames without a pose"
        )
    if len(rows) > 1:
        a, b = rows[0], rows[-1]
        print(
            f"{b['frames']} / {a['frames']} frames: peak RSS x{b['peak_rss_mb'] / a['peak_rss_mb']:.3f}, "
            f"time per frame x{b['s_per_frame'] / a['s_per_frame']:.3f}, lost per 1000 frames "
            f"{a['lost_per_1000']:.1f} -> {b['lost_per_1000']:.1f}"
        )
    print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
