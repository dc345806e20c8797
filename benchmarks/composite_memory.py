"""Composite memory in video length: peak RSS of `occlusar composite` on a short and a 16x longer video.

    nice .venv/bin/python benchmarks/composite_memory.py [--frames 60 960] [--work DIR] [--no-masks]

The video is the bundled sample's (data/sample_scene: 60 frames, 640x480) played forwards and backwards
until it has the requested length, with its true poses (`--poses-in`), true intrinsics and true scene mesh
(`--mesh`), so no reconstruction is needed and every frame draws both virtual objects. Frames stream
through the reader and writer threads, so the peak should not grow with the number of frames; the script
prints peak RSS (VmHWM of the composite process) and wall time per length, and the ratio long / short.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from occlusar.bench.harness import ping_pong

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_scene"


def make_inputs(work: Path, n: int) -> tuple[Path, Path]:
    """A video of n frames (the sample's, ping-ponged) and its TUM poses; returns (video, poses)."""
    from occlusar.poses_io import read_tum, write_tum
    from occlusar.video_io import VideoWriter, open_frames

    src = open_frames(SAMPLE / "video.mp4")
    frames = [rgb for _, _, rgb in src.frames()]
    _, wfc = read_tum(SAMPLE / "truth" / "video_world_from_cam.txt")
    idx = ping_pong(len(frames), n)
    video, poses = work / f"video_{n}.mp4", work / f"poses_{n}.txt"
    if not video.exists():
        with VideoWriter(video, src.fps, src.width, src.height) as w:
            for i in idx:
                w.write(frames[i])
    write_tum(poses, np.arange(n) / src.fps, [wfc[i] for i in idx])
    return video, poses


def composite_peak(work: Path, n: int, masks: bool) -> dict:
    """Run `occlusar composite` on the n-frame video; its peak RSS (MiB), wall time and summary."""
    from occlusar.bench.runner import run_cli

    video, poses = make_inputs(work, n)
    args = [
        "composite",
        video,
        "-w",
        work / f"ws_{n}",
        "-o",
        work / f"out_{n}.mp4",
        "--poses-in",
        poses,
        "--intrinsics",
        SAMPLE / "truth" / "intrinsics.json",
        "--mesh",
        SAMPLE / "truth" / "scene.ply",
        "--force",
    ]
    for obj in sorted((SAMPLE / "virtual").glob("*.obj")):
        args += ["--virtual", obj]
    if masks:
        args += ["--masks", work / f"masks_{n}"]
    out = run_cli([str(a) for a in args], work / f"composite_{n}.log")
    if out.status != "ok":
        raise SystemExit(f"composite on {n} frames failed: {out.error} (log: {out.log})")
    return {
        "frames": n,
        "peak_rss_mb": out.peak_rss_mb,
        "wall_s": out.wall_s,
        "fps": round(n / out.wall_s, 1),
        "command": out.cmd,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, nargs="+", default=[60, 960])
    ap.add_argument("--work", type=Path, help="folder for the videos and outputs (default: a temporary one)")
    ap.add_argument("--no-masks", action="store_true", help="do not write the mask PNGs")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="composite_memory_"))
    work.mkdir(parents=True, exist_ok=True)
    rows = [composite_peak(work, n, not args.no_masks) for n in args.frames]
    for r in rows:
        print(f"{r['frames']:5d} frames: peak RSS {r['peak_rss_mb']:.0f} MiB, {r['wall_s']:.1f} s ({r['fps']} fps)")
    if len(rows) > 1:
        a, b = rows[0], rows[-1]
        print(
            f"{b['frames']} / {a['frames']} frames: peak RSS x{b['peak_rss_mb'] / a['peak_rss_mb']:.3f} "
            f"(+{b['peak_rss_mb'] - a['peak_rss_mb']:.0f} MiB) for x{b['frames'] / a['frames']:.0f} the frames"
        )
    print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
