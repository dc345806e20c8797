"""`occlusar composite` with shadows against `--no-shadows`, from process start, on light_shadows' scenes.

    nice .venv/bin/python benchmarks/shadows_cli_speed.py --out OUT.json [--rounds 4] [--tree DIR --tree DIR]
        CLIP [CLIP ...]

A CLIP is a folder `benchmarks/light_shadows.py --out D --seeds S --frames F` wrote (D/<light>_<seed>: its
`scene/` and the light it estimated, `light.json`). Each round runs, per tree (the order alternating between
rounds) and per clip, the real command on the clip's lossless frames with the true poses and mesh and that
light, once `--shadows` and once `--no-shadows` (their order alternating too), each a fresh process. The
issue's speed figure is the call ratio, wall(no shadows) / wall(shadows) from process start; the CPU ratio
(the children's rusage) is printed beside it. With `--tree DIR` (repeated) each tree's `occlusar` runs (DIR/src
first on PYTHONPATH: e.g. two commits from `git archive`), named by the folder; without, the installed one.
Medians of the rounds per tree and clip; compare only the ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from occlusar.synth import read_truth

BIN = Path(sys.executable).parent / "occlusar"


def command(clip: Path, shadows: bool, dest: Path) -> list[str]:
    """The composite command line of one clip, as light_shadows' own composite (true poses and mesh)."""
    scene = clip / "scene"
    tr = read_truth(scene)
    K = tr.K_video
    cmd = [str(BIN), "composite", str(scene / "video_frames")]
    for obj in sorted((scene / "virtual").glob("*.obj")):
        cmd += ["--virtual", str(obj)]
    return cmd + [
        "--poses-in",
        str(scene / "truth" / "video_world_from_cam.txt"),
        "--intrinsics",
        f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}",
        "--mesh",
        str(tr.scene_ply),
        "--light",
        str(clip / "light.json"),
        "--shadows" if shadows else "--no-shadows",
        "-o",
        str(dest / "out.mp4"),
        "--overwrite",
        "--force",
        "-w",
        str(dest / "ws"),
    ]


def timed(cmd: list[str], env: dict) -> tuple[float, float]:
    """Wall and CPU seconds (the child's, all threads) of one command."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode:
        raise SystemExit(f"failed ({r.returncode}): {' '.join(cmd)}\n{r.stderr[-2000:]}")
    return wall, after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("clips", type=Path, nargs="+")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--tree", type=Path, action="append", default=[], dest="trees")
    args = ap.parse_args()
    trees = args.trees or [None]
    names = [t.name if t else "installed" for t in trees]
    runs = {n: {str(c): {"wall": {"s": [], "n": []}, "cpu": {"s": [], "n": []}} for c in args.clips} for n in names}
    for r in range(args.rounds):
        order = list(zip(trees, names))
        for tree, name in order if r % 2 == 0 else order[::-1]:
            env = dict(os.environ, PYOPENGL_PLATFORM="egl")
            if tree is not None:
                env["PYTHONPATH"] = os.pathsep.join([str(tree / "src"), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
            for clip in args.clips:
                for shadows in (True, False) if r % 2 == 0 else (False, True):
                    key = "s" if shadows else "n"
                    dest = args.out.with_suffix(".runs") / name / f"{clip.parent.name}_{clip.name}" / key
                    dest.mkdir(parents=True, exist_ok=True)
                    wall, cpu = timed(command(clip, shadows, dest), env)
                    runs[name][str(clip)]["wall"][key].append(round(wall, 3))
                    runs[name][str(clip)]["cpu"][key].append(round(cpu, 3))
        print(f"round {r + 1} load {os.getloadavg()[0]:.1f}", flush=True)
    summary = {}
    for name in names:
        for clip in args.clips:
            d = runs[name][str(clip)]
            call = [n / s for n, s in zip(d["wall"]["n"], d["wall"]["s"])]
            cpu = [n / s for n, s in zip(d["cpu"]["n"], d["cpu"]["s"])]
            summary[f"{name} {clip.parent.name}/{clip.name}"] = {
                "call_ratio": round(float(np.median(call)), 3),
                "call_ratio_rounds": [round(x, 3) for x in call],
                "cpu_ratio": round(float(np.median(cpu)), 3),
                "wall_s_shadows_no_shadows": [round(float(np.median(d["wall"][k])), 2) for k in "sn"],
            }
    args.out.write_text(json.dumps({"runs": runs, "summary": summary}, indent=1))
    for k, v in summary.items():
        print(k, json.dumps(v))


if __name__ == "__main__":
    main()
