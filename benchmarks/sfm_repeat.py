"""Does `occlusar reconstruct --until sfm` give the same model twice? Each run in a fresh workspace, then every
step's output compared across the runs: pairs.txt, each database table (keypoints, descriptors, matches,
two-view geometries: md5 of its rows sorted by key) and the sparse model's files, byte for byte. The first step
that differs is where the runs part; the exit status is 1 when any does.

    python benchmarks/sfm_repeat.py --photos DIR --work W [--runs 2] [-- EXTRA reconstruct OPTIONS]
    python benchmarks/sfm_repeat.py --photos /tmp/scaling/room100/photos --work /tmp/rep -- --matcher retrieval \
        --quality draft --workers 0

The photos of `benchmarks/scaling.py --photos 100` (OUT/room100/photos) are the set the sixteenth round found
differing (docs/scaling.md, "The same photos, the same model").
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import sqlite3
import sys
from pathlib import Path

from occlusar.bench.runner import run_cli

TABLES = ("keypoints", "descriptors", "matches", "two_view_geometries")
MODEL_FILES = ("cameras.bin", "frames.bin", "images.bin", "points3D.bin", "rigs.bin")


def digests(ws: Path) -> dict[str, str]:
    """{what: md5} of one workspace's SfM outputs ("-" where a file is missing)."""

    def md5(b: bytes) -> str:
        return hashlib.md5(b).hexdigest()[:12]

    out = {"pairs.txt": md5((ws / "pairs.txt").read_bytes()) if (ws / "pairs.txt").is_file() else "-"}
    con = sqlite3.connect(f"file:{ws / 'database.db'}?mode=ro", uri=True)
    try:
        for t in TABLES:
            out[t] = md5(repr(sorted(con.execute(f"SELECT * FROM {t}"))).encode())
    finally:
        con.close()
    for f in MODEL_FILES:
        p = ws / "sparse" / f
        out[f"sparse/{f}"] = md5(p.read_bytes()) if p.is_file() else "-"
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--photos", type=Path, required=True)
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("extra", nargs="*", help="reconstruct options after --")
    a = ap.parse_args()
    runs = []
    for i in range(a.runs):
        ws = a.work / f"run{i}"
        shutil.rmtree(ws, ignore_errors=True)
        out = run_cli(["reconstruct", a.photos, "-w", ws, "--until", "sfm", *a.extra], a.work / f"run{i}.log")
        if out.status != "ok":
            print(f"run {i} failed: {out.error or out.rc} (log {out.log})", file=sys.stderr)
            return 2
        runs.append(digests(ws))
        print(f"run {i}: {out.wall_s} s")
    differ = False
    for key in runs[0]:
        values = [r[key] for r in runs]
        same = len(set(values)) == 1
        differ |= not same
        print(f"{key:24s} {'same' if same else 'DIFFERENT'}  {' '.join(values)}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
