"""Same-run speed A/B of `fuse` between two source trees (e.g. an older commit against the working tree).

    git archive COMMIT src benchmarks | tar -x -C /tmp/before
    nice .venv/bin/python benchmarks/rgbd_speed_ab.py /tmp/before . [--rounds 2] [--frames 60]

Each round runs, per tree in a child process, benchmarks/rgbd_speed.py's fuse_speed on the first N frames of
tum_fr1_rpy at 640x480 and at 170x128 (the tree's own code), alternating trees so that a change of machine
load hits both. Prints one JSON line per tree, resolution and round.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import json, sys, tempfile
from pathlib import Path
tree, rgbd, n = Path(sys.argv[1]).resolve(), Path(sys.argv[2]), int(sys.argv[3])
sys.path[:0] = [str(tree / "src"), str(tree / "benchmarks")]
import occlusar, rgbd_speed as B
from occlusar.rgbd.fuse import FuseConfig, open_sequence
assert Path(occlusar.__file__).resolve().is_relative_to(tree), occlusar.__file__
seq = open_sequence(FuseConfig(rgbd=rgbd))
with tempfile.TemporaryDirectory() as tmp:
    small = B.resized_copy(seq, Path(tmp) / "small", 170, 128, n)
    for name, path in (("640x480", rgbd), ("170x128", small)):
        print(json.dumps({"tree": str(sys.argv[1]), "size": name, **B.fuse_speed(path, n)}), flush=True)
"""

DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "tum_fr1_rpy"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("trees", nargs="+", type=Path)
    ap.add_argument("--rgbd", type=Path, default=DEFAULT)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=2)
    a = ap.parse_args()
    for _ in range(a.rounds):
        for tree in a.trees:
            subprocess.run(
                [sys.executable, "-c", CHILD, str(tree), str(a.rgbd), str(a.frames)],
                check=True,
                stderr=subprocess.DEVNULL,
            )


if __name__ == "__main__":
    main()
