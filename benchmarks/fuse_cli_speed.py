"""`occlusar fuse` from process start on TUM fr1_rpy: fps and ATE, source trees A/B in the same rounds.

    git archive COMMIT src | tar -x -C /tmp/before
    python -m compileall -q /tmp/before/src src
    .venv/bin/python benchmarks/fuse_cli_speed.py [RGBD_DIR] --trees /tmp/before . [--rounds 3]

Each round runs the real command `python -m occlusar fuse RGBD_DIR -w WORK/<tree> --force` once per tree
(DIR/src first on PYTHONPATH), alternating, and reads the trajectory it wrote: fps from process start
(frames / the command's wall time), the stage's own fps, its CPU seconds, ATE RMSE against groundtruth.txt
(TUM's definition, `metrics.ate_by_time`). Medians of the rounds with the machine's load; compare the
figures of one run. First each tree fuses 5 frames, untimed, so that its numba cache is warm (--no-warm skips
it); compile each tree's Python first (this environment writes no bytecode), or its imports count in full.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
from pathlib import Path

from occlusar.bench.runner import run_cli
from occlusar.metrics import ate_by_time
from occlusar.poses_io import read_tum

DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "tum_fr1_rpy"


def fuse_once(rgbd: Path, ws: Path, tree: Path, log: Path, extra: tuple = ()) -> dict:
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    env = {"PYTHONPATH": str(tree.resolve() / "src")}
    out = run_cli(["fuse", str(rgbd), "-w", str(ws), "--force", *extra], log, env=env)
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.status != "ok":
        raise SystemExit(f"fuse failed: {out.error} (log {out.log})")
    stats = json.loads((ws / "manifest.json").read_text())["stages"]["fuse"]["stats"]
    te, Pe = read_tum(ws / "trajectory.txt")
    tg, Pg = read_tum(rgbd / "groundtruth.txt")
    ate = ate_by_time(te, Pe, tg, Pg)
    return {
        "wall_s": out.wall_s,
        "fps": stats["frames"] / out.wall_s,
        "stage_fps": stats["fps"],
        "cpu_s": round(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime, 2),
        "ate_cm": round(100 * ate["rmse_m"], 3),
        "tracked": stats["tracked"],
        "frames": stats["frames"],
        "split_ms": {k: stats.get(k) for k in ("raycast_ms", "icp_ms", "integrate_ms", "integrate_wait_ms")},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("rgbd", nargs="?", type=Path, default=DEFAULT)
    ap.add_argument("--trees", type=Path, nargs="+", required=True)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--work", type=Path, default=Path("/tmp/fuse_cli_speed"))
    ap.add_argument("--no-warm", action="store_true", help="skip the untimed 5-frame run per tree")
    args = ap.parse_args()
    if not args.no_warm:
        for i, tree in enumerate(args.trees):
            fuse_once(args.rgbd, args.work / f"ws{i}", tree, args.work / f"warm{i}.log", ("--max-frames", "5"))
    rows: dict[str, list[dict]] = {}
    loads = []
    for r in range(args.rounds):
        for i, tree in enumerate(args.trees):
            name = f"{i}:{tree}"
            loads.append(os.getloadavg()[0])
            s = fuse_once(args.rgbd, args.work / f"ws{i}", tree, args.work / f"fuse{i}_{r}.log")
            rows.setdefault(name, []).append(s)
            print(f"round {r + 1} {name}: {json.dumps(s)}", flush=True)
    print(f"\nmedian of {args.rounds} interleaved rounds; load (1 min) {min(loads):.1f}-{max(loads):.1f}")
    first = None
    for name, rs in rows.items():
        med = lambda k, rs=rs: statistics.median(x[k] for x in rs)
        first = first or rs
        ratio = statistics.median(x["fps"] / f["fps"] for x, f in zip(rs, first))
        print(
            f"{name}: {med('fps'):.2f} fps from process start ({ratio:.2f} x the first tree, per round), stage "
            f"{med('stage_fps'):.2f} fps, CPU {med('cpu_s'):.1f} s, ATE RMSE {med('ate_cm'):.3f} cm (rounds "
            f"{[x['ate_cm'] for x in rs]}), tracked {rs[0]['tracked']}/{rs[0]['frames']}"
        )


if __name__ == "__main__":
    main()
