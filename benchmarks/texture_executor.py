"""The texture stage in this process against its per-view tests on a local pool: wall and CPU seconds (this
process and every descendant: the pool's workers and their server), the median of N interleaved rounds, and whether
the written files are byte-identical. Each run is a fresh process (as the stage runs once per reconstruct: numba's
first calls and the per-process caches count), the variants interleaved.

    python benchmarks/texture_executor.py --ws WS --work DIR [--rounds 3] [--workers 2]

WS is a workspace with the mesh and undistort stages done (it is copied to DIR, not written). Variants:
  one        a local executor of 1 process: all in this process, on one thread
  here       a local executor of 2 processes, the scene below texture.DISTRIBUTE_FROM or not: the per-view tests
             in this process on 2 threads (the rasterisers release the GIL)
  pool-warm  a pool started and used before the stage (as in reconstruct, after depth and depth_filter)
  pool-cold  a pool started by the stage itself
The pool variants force the per-view tasks whatever the scene's size (texture.LOCAL_DISTRIBUTE_FROM = 0).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import psutil

from occlusar.bench.harness import median_interleaved  # noqa: E402
from occlusar.executors import Executor, ExecutorConfig  # noqa: E402
from occlusar.mesh import texture  # noqa: E402
from occlusar.workspace import Workspace  # noqa: E402


def tree_cpu() -> float:
    """CPU seconds of this process and its live descendants."""
    me = psutil.Process()
    total = 0.0
    for p in [me] + me.children(recursive=True):
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except psutil.NoSuchProcess:
            pass
    return total


def files_hash(ws: Workspace) -> str:
    return hashlib.sha1(b"".join(p.read_bytes() for p in sorted(ws.mesh_dir.glob("scene_textured*")))).hexdigest()[:12]


def run(ws: Workspace, variant: str, workers: int) -> dict:
    ex = None
    if variant == "one":
        ex = Executor(ExecutorConfig("local", workers=1))
    elif variant == "here":
        texture.LOCAL_DISTRIBUTE_FROM = float("inf")
        ex = Executor(ExecutorConfig("local", workers=workers))
    else:
        texture.LOCAL_DISTRIBUTE_FROM = 0
        ex = Executor(ExecutorConfig("local", workers=workers), preload=("occlusar.mesh.texture_views",))
        if variant == "pool-warm":
            ex.start()
            ex.map(len, [str(i) for i in range(4 * workers)], desc="warm-up")
    c0, t0 = tree_cpu(), time.perf_counter()
    res = texture.run_texture(ws, texture.TextureConfig(), force=True, executor=ex)
    wall, cpu = time.perf_counter() - t0, tree_cpu() - c0
    if ex is not None:
        ex.close()
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "hash": files_hash(ws),
        "views_by_executor": res.stats["views_tested_by_executor"],
        "faces": res.stats["faces"],
        "views": res.stats["views"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ws", type=Path, required=True)
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--variants", default="one,here,pool-warm")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)  # one run in this process: JSON on stdout
    a = ap.parse_args()
    if a.one:
        print("RESULT " + json.dumps(run(Workspace(a.ws), a.one, a.workers)))
        return
    variants = a.variants.split(",")
    spaces = {}
    for v in variants:
        dst = a.work / v
        if not dst.exists():
            shutil.copytree(a.ws, dst)
        spaces[v] = Workspace(dst)

    def one(v: str) -> dict:
        proc = subprocess.run(
            [
                sys.executable,
                __file__,
                "--ws",
                str(spaces[v].root),
                "--work",
                str(a.work),
                "--workers",
                str(a.workers),
                "--one",
                v,
            ],
            capture_output=True,
            text=True,
            check=True,
        )
        out = json.loads(next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))[7:])
        print(f"{v}: wall {out['wall_s']:.2f} s, cpu {out['cpu_s']:.2f} s, files {out['hash']}", flush=True)
        return out

    best = median_interleaved({v: (lambda v=v: one(v)) for v in variants}, a.rounds)
    first = best[variants[0]]
    print(f"\n{first['faces']} faces x {first['views']} views, median of {a.rounds}, {a.workers} workers:")
    for v, out in best.items():
        print(
            f"  {v:10s} wall {out['wall_s']:.2f} s ({out['wall_s'] / first['wall_s']:.2f}x)  cpu {out['cpu_s']:.2f} s"
            f"  views by executor {out['views_by_executor']}  files {'same' if out['hash'] == first['hash'] else 'DIFFERENT'}"
        )


if __name__ == "__main__":
    main()
