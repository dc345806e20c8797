"""Repeated `occlusar fuse` runs on one synthetic room sequence: does every run finish, and with what ATE?

    nice .venv/bin/python benchmarks/fuse_repeat.py [--scene DIR] [--runs 20] [--frames 40] [--timeout 300]

Writes (once; kept when present with the same options) a Kinect-noise synthetic sequence of the closed room
variant (`occlusar.synth`, room=True: depths 1.5-7 m, about half beyond fuse's default --max-depth of 4 m) at
720x540, then runs the real CLI `python -m occlusar fuse SCENE/rgbd -w WS_i` `--runs` times, each in a fresh
workspace and killed after `--timeout` seconds (counted as not finished). Prints one row per run (finished,
exit code, wall seconds, tracked frames, ATE RMSE against the truth) and a JSON summary. `--tree DIR` runs
another source tree's occlusar (e.g. an older commit from `git archive`) on the same sequence.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from occlusar.metrics import ate_by_time
from occlusar.poses_io import read_tum


def room_sequence(root: Path, frames: int) -> Path:
    """The room scene's folder (generated unless already there with the same options)."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    from occlusar.synth.generate import SynthConfig, generate_scene

    generate_scene(
        root,
        SynthConfig(
            n_photos=0,
            n_frames=frames,
            video_width=720,
            video_height=540,
            rgbd_noise=True,
            video_frames=False,
            room=True,
        ),
    )
    return root


def fuse_once(scene: Path, ws: Path, timeout: float, tree: Path | None) -> dict:
    """One `occlusar fuse` subprocess: finished, exit code, wall time, tracked frames, ATE (m) or None."""
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(Path(tree).resolve() / "src")
    t0 = time.perf_counter()
    try:
        p = subprocess.run(
            [sys.executable, "-m", "occlusar", "-q", "fuse", str(scene / "rgbd"), "-w", str(ws)],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=env,
        )
        finished, code, err = True, p.returncode, p.stderr.strip().splitlines()[-1:] or [""]
    except subprocess.TimeoutExpired:
        finished, code, err = False, None, [f"killed after {timeout:g} s"]
    wall = time.perf_counter() - t0
    row = {
        "finished": finished,
        "exit": code,
        "wall_s": round(wall, 1),
        "tracked": None,
        "ate_m": None,
        "error": err[0] if code else "",
    }
    if finished and code == 0:
        te, Pe = read_tum(ws / "trajectory.txt")
        tg, Pg = read_tum(scene / "truth" / "video_world_from_cam.txt")
        row["tracked"] = int(np.isfinite(Pe[:, 0, 3]).sum())
        row["ate_m"] = ate_by_time(te, Pe, tg, Pg)["rmse_m"]
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", type=Path, default=Path(tempfile.gettempdir()) / "occlusar_room")
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds before a run counts as hung")
    ap.add_argument("--tree", type=Path, help="run this source tree's occlusar instead of the installed one")
    ap.add_argument("--work", type=Path, help="workspaces here (default: a temporary folder)")
    a = ap.parse_args()
    scene = room_sequence(a.scene, a.frames)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = a.work or Path(tmp)
        print("| run | finished | exit | wall s | tracked | ATE mm |\n|---|---|---|---|---|---|", flush=True)
        for i in range(a.runs):
            r = fuse_once(scene, work / f"ws_{i:02d}", a.timeout, a.tree)
            rows.append(r)
            ate = f"{r['ate_m'] * 1000:.2f}" if r["ate_m"] is not None else "-"
            print(
                f"| {i + 1} | {'yes' if r['finished'] else 'NO'} | {r['exit']} | {r['wall_s']} | "
                f"{r['tracked'] if r['tracked'] is not None else '-'}/{a.frames} | {ate} |"
                + (f" {r['error']}" if r["error"] else ""),
                flush=True,
            )
    ates = [r["ate_m"] for r in rows if r["ate_m"] is not None]
    print(
        json.dumps(
            {
                "tree": str(a.tree) if a.tree else "installed",
                "runs": len(rows),
                "finished": sum(r["finished"] for r in rows),
                "exit_0": sum(r["exit"] == 0 for r in rows),
                "frames": a.frames,
                "size": "720x540",
                "ate_mm_min": round(min(ates) * 1000, 3) if ates else None,
                "ate_mm_max": round(max(ates) * 1000, 3) if ates else None,
                "wall_s_max": max(r["wall_s"] for r in rows) if rows else None,
            }
        )
    )


if __name__ == "__main__":
    main()
