"""Scaling benchmark: the large generator room at 25, 100 and 300 photos (random order) through reconstruct.

Per scene: time per photo of every stage (from the workspace manifest), peak memory (occlusar.bench.harness.MemoryWatch:
the reconstruct process and its worker processes, sampled every 0.2 s), registered fraction and mesh
accuracy against the true room (the reconstruction mapped onto the truth by the similarity of the camera
centres). Writes OUT/scaling.json and OUT/scaling.png.

    python benchmarks/scaling.py --out /tmp/scaling --photos 25 100 300 [--until mapping] [--width 400]
    python benchmarks/scaling.py --out /tmp/scaling --speedup WS --rounds 3   # dense stage, 1 vs 2 local processes
    python benchmarks/scaling.py --out /tmp/scaling --photos 300 100 --bare --rounds 2   # against bare pycolmap

`--bare`: each scene's reconstruct is timed against a bare pycolmap SfM of the same photos with the same
matching (pycolmap's extract_features, then for retrieval a visual index trained on the set's own sample by
occlusar's rule and pycolmap's `match_vocabtree` with the same neighbours per photo, or `match_exhaustive`;
then `incremental_mapping`, every other option pycolmap's default), in this process; `--rounds` rounds, the
order of the two alternating (reconstruct first in the first round), each reconstruct in a fresh workspace;
the bare model's registration and camera errors against the truth too.

CPU seconds count the command and every process under it: this process is made a child subreaper, so
the local pool's forkserver and workers, orphaned for a moment when the command exits, are reaped here
and their CPU time lands in RUSAGE_CHILDREN.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from occlusar.bench.harness import MemoryWatch, become_subreaper, children_cpu_s, reap_orphans

STAGES = (
    "image_import",
    "camera_init",
    "features",
    "matching",
    "verification",
    "mapping",
    "alignment",
    "undistort",
    "depth",
    "depth_filter",
    "mesh",
)


def run_sampled(cmd: list[str], log: Path) -> tuple[float, int, list, float]:
    """Run `cmd`; returns (wall s, peak memory bytes, [(t, summed RSS)] samples, CPU s of it and its workers)."""
    become_subreaper()
    cpu0 = children_cpu_s()
    t0 = time.perf_counter()
    with open(log, "w") as f:
        p = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT)
        with MemoryWatch(p.pid, interval_s=0.2) as mem:
            p.wait()
    wall = time.perf_counter() - t0
    if p.returncode:
        raise SystemExit(f"{' '.join(cmd)} exited {p.returncode}; see {log}")
    reap_orphans()
    return wall, mem.peak_bytes, mem.samples, children_cpu_s() - cpu0


def score(scene: Path, ws_root: Path) -> dict:
    """Registered fraction and mesh accuracy of a workspace against the room's truth."""
    from occlusar.bench.evaluate import camera_errors, mesh_vs_truth, sfm_model_summary
    from occlusar.workspace import Workspace

    ws = Workspace(ws_root)
    truth = {
        k: np.array(v) for k, v in json.loads((scene / "truth" / "photos_world_from_cam.json").read_text()).items()
    }
    summary, est = sfm_model_summary(ws.sparse_scene_dir)
    out = {
        "registered": summary["registered"],
        "registered_fraction": summary["registered"] / len(truth),
        "mean_reprojection_error_px": summary["mean_reprojection_error_px"],
    }
    errs, sim = camera_errors(est, truth)
    out["median_rotation_error_deg"] = errs.get("median_rotation_error_deg")
    out["median_center_error_m"] = errs.get("median_center_error_m")
    if sim is not None and ws.scene_ply.exists():
        m = mesh_vs_truth(ws.scene_ply, scene / "truth" / "scene.ply", sim, n_samples=50_000)
        out.update(mesh_accuracy_m=m["accuracy_m"], mesh_precision_2cm=m.get("precision@2cm"))
    return out


def bare_same_options(images: Path, work: Path, matcher: str, num_neighbours: int = 15) -> dict:
    """Bare pycolmap SfM of `images` in this process: extract_features, then retrieval (a visual index trained on
    the set's own descriptors as occlusar trains it, pycolmap's match_vocabtree with `num_neighbours` per photo)
    or exhaustive matching, then incremental_mapping; pycolmap's defaults otherwise. Stage times, wall and CPU
    seconds (every thread of this process), and the model that registered the most photos."""
    from occlusar.sfm import colmap_adapter as colmap
    from occlusar.sfm import retrieval

    pycolmap = colmap._pycolmap()
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    db = work / "database.db"
    t0, c0 = time.perf_counter(), time.process_time()
    with colmap.colmap_log(work / "bare.log"):
        pycolmap.extract_features(str(db), str(images), device=pycolmap.Device.cpu)
        t1, c1 = time.perf_counter(), time.process_time()
        if matcher == "exhaustive":
            pycolmap.match_exhaustive(str(db), device=pycolmap.Device.cpu)
        else:
            feats = colmap.read_features(db)
            sample = retrieval.sample_descriptors({k: d for k, (_, d) in feats.items()})
            del feats
            tree = work / "vocab_tree.bin"
            colmap.build_vocab_tree(sample, tree, retrieval.num_words(len(sample)))
            pairing = pycolmap.VocabTreePairingOptions()
            pairing.vocab_tree_path = str(tree)
            pairing.num_images = min(num_neighbours, len(list(images.iterdir())) - 1) + 1  # the query comes back too
            pycolmap.match_vocabtree(str(db), pairing_options=pairing, device=pycolmap.Device.cpu)
        t2, c2 = time.perf_counter(), time.process_time()
        (work / "sparse").mkdir()
        recs = pycolmap.incremental_mapping(str(db), str(images), str(work / "sparse"))
        t3 = time.perf_counter()
    cpu = time.process_time() - c0
    best = max(recs, key=lambda k: recs[k].num_reg_images()) if recs else None
    return {
        "wall_s": round(t3 - t0, 2),
        "cpu_s": round(cpu, 2),
        "extract_s": round(t1 - t0, 2),
        "match_s": round(t2 - t1, 2),
        "map_s": round(t3 - t2, 2),
        "cpu_split_s": {"extract": round(c1 - c0, 2), "match": round(c2 - c1, 2), "map": round(c0 + cpu - c2, 2)},
        "best_model": str(work / "sparse" / str(best)) if best is not None else None,
    }


def score_bare(scene: Path, model_dir: str | None) -> dict:
    """Registration and camera errors of the bare model against the room's truth."""
    from occlusar.bench.evaluate import camera_errors, sfm_model_summary

    if model_dir is None:
        return {"registered": 0}
    truth = {
        k: np.array(v) for k, v in json.loads((scene / "truth" / "photos_world_from_cam.json").read_text()).items()
    }
    summary, est = sfm_model_summary(Path(model_dir))
    errs, _ = camera_errors(est, truth)
    return {
        "registered": summary["registered"],
        "mean_reprojection_error_px": summary["mean_reprojection_error_px"],
        "median_rotation_error_deg": errs.get("median_rotation_error_deg"),
        "median_center_error_m": errs.get("median_center_error_m"),
    }


def run_scene(n: int, out: Path, args, bare_first: bool = False) -> dict:
    from occlusar.synth.rooms import RoomConfig, generate_room
    from occlusar.workspace import Workspace

    scene = out / f"room{n}"
    generate_room(scene, RoomConfig(n_photos=n, seed=n, width=args.width, height=args.width * 3 // 4))
    ws_root = out / f"ws{n}"
    bare = None
    if args.bare and bare_first:  # the photos themselves: at this size the working copies are their copies
        bare = bare_same_options(scene / "photos", out / f"bare{n}", args.matcher)
    if (args.fresh or args.bare) and not args.collect:
        shutil.rmtree(ws_root, ignore_errors=True)
    cmd = [
        sys.executable,
        "-m",
        "occlusar",
        "reconstruct",
        str(scene / "photos"),
        "-w",
        str(ws_root),
        "--matcher",
        args.matcher,
        "--quality",
        "draft",
        "--until",
        args.until,
        "--workers",
        str(args.workers),
    ]
    samples, cpu = [], float("nan")
    if args.collect:  # score a workspace an earlier (or still running) command wrote; no timing of our own
        wall, peak = float("nan"), float("nan")
    else:
        wall, peak, samples, cpu = run_sampled(cmd, out / f"reconstruct{n}.log")
    ws = Workspace(ws_root)
    stages = {s: ws.stage(s).wall_s for s in STAGES if ws.stage(s) is not None}
    res = {
        "photos": n,
        "wall_s": wall,
        "cpu_s": cpu,
        "cpu_per_photo_s": cpu / n,
        "peak_rss_mb": peak / 2**20,
        "stage_s": stages,
        "per_photo_s": {s: t / n for s, t in stages.items()},
        "total_per_photo_s": sum(stages.values()) / n,
        "matching": ws.stage("matching").stats,
        "command": " ".join(cmd),
        "load_average": os.getloadavg(),
        "rss_mb_every_2s": [round(r / 2**20) for _, r in samples[::10]],
    }
    res.update(score(scene, ws_root))
    if args.bare:
        if bare is None:
            bare = bare_same_options(scene / "photos", out / f"bare{n}", args.matcher)
        bare["load_average"] = os.getloadavg()
        bare.update(score_bare(scene, bare["best_model"]))
        res["bare"] = bare
        res["order"] = "bare first" if bare_first else "reconstruct first"
        res["ratio_to_bare"] = round(wall / bare["wall_s"], 3)
        res["cpu_ratio_to_bare"] = round(cpu / bare["cpu_s"], 3)
    print(json.dumps({k: v for k, v in res.items() if k != "command"}, default=float), flush=True)
    return res


_SPEEDUP_RUN = """
import json, sys, time
from occlusar.executors import Executor, ExecutorConfig
from occlusar.pipeline import dense
from occlusar.workspace import Workspace
ws = Workspace(sys.argv[1])
cfg = ExecutorConfig('local', int(sys.argv[2]))
# as reconstruct does it: the pool's forkserver starts with the command (there, beside SfM); a tree from
# before the forkserver pool (for before/after runs) spawns its pool in the depth stage
ex = Executor(cfg, preload=dense.TASK_MODULES).start() if hasattr(dense, "TASK_MODULES") else Executor(cfg)
with ex:
    t = time.perf_counter()
    if hasattr(dense, "DenseRunConfig"):
        dense.run_dense(ws, dense.DenseRunConfig(sys.argv[3], until='depth_filter'), force=True, executor=ex)
    else:  # a tree from before DenseRunConfig (before/after runs)
        dense.run_dense(ws, sys.argv[3], until='depth_filter', force=True, executor=ex)
    t = time.perf_counter() - t
print(json.dumps({"depth_s": ws.stage("depth").wall_s, "depth_filter_s": ws.stage("depth_filter").wall_s,
                  "run_dense_s": t, "depth": ws.stage("depth").stats, "depth_filter": ws.stage("depth_filter").stats}))
"""


def speedup(ws_src: Path, out: Path, rounds: int, quality: str = "draft") -> dict:
    """Depth + depth_filter of a finished workspace recomputed with 1 and 2 local processes, alternated, each in
    a fresh interpreter; per run the two stages' wall times, the command's wall and CPU seconds (workers
    included) and the per-view task totals."""
    become_subreaper()
    times = {1: [], 2: []}
    for _ in range(rounds):
        for workers in (1, 2):
            ws = out / f"speedup_ws{workers}"
            shutil.rmtree(ws, ignore_errors=True)
            shutil.copytree(
                ws_src,
                ws,
                ignore=shutil.ignore_patterns(
                    "depth", "depth_filtered", "mesh", "depth_previews", "composite", "masks", "*.mp4", "tracking"
                ),
            )
            cpu0, t0 = children_cpu_s(), time.perf_counter()
            res = subprocess.run(
                [sys.executable, "-c", _SPEEDUP_RUN, str(ws), str(workers), quality], capture_output=True, text=True
            )
            wall = time.perf_counter() - t0
            reap_orphans()
            if res.returncode:
                raise SystemExit(res.stderr[-2000:])
            o = json.loads(res.stdout.strip().splitlines()[-1])
            row = {
                "depth_s": o["depth_s"],
                "depth_filter_s": o["depth_filter_s"],
                "run_dense_s": round(o["run_dense_s"], 3),
                "command_s": round(wall, 2),
                "command_cpu_s": round(children_cpu_s() - cpu0, 2),
                "task_s": {k: o[k].get("task_s_total") for k in ("depth", "depth_filter")},
                "task_cpu_s": {k: o[k].get("task_cpu_s_total") for k in ("depth", "depth_filter")},
                "load_average": os.getloadavg(),
            }
            times[workers].append(row)
            print(workers, "process(es):", json.dumps(row), flush=True)

    def dense(t: dict) -> float:
        return t["depth_s"] + t["depth_filter_s"]

    best = {w: min(dense(t) for t in v) for w, v in times.items()}
    per_round = [dense(a) / dense(b) for a, b in zip(times[1], times[2])]
    return {
        "quality": quality,
        "runs": times,
        "speedup_best": best[1] / best[2],
        "speedup_median": float(np.median(per_round)),
        "speedup_per_round": per_round,
        "speedup_depth_per_round": [a["depth_s"] / b["depth_s"] for a, b in zip(times[1], times[2])],
        "speedup_filter_per_round": [a["depth_filter_s"] / b["depth_filter_s"] for a, b in zip(times[1], times[2])],
    }


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["photos"] for r in results]
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    stages = [s for s in STAGES if any(s in r["per_photo_s"] for r in results)]
    bottom = np.zeros(len(n))
    for s in stages:
        v = np.array([r["per_photo_s"].get(s, 0.0) for r in results])
        ax[0].bar([str(x) for x in n], v, bottom=bottom, label=s, color=plt.cm.tab20(STAGES.index(s)))
        bottom += v
    ax[0].set_title("wall time per photo by stage (s)")
    ax[0].set_xlabel("photos")
    ax[0].legend(fontsize=7)
    ax[1].plot(n, [r["peak_rss_mb"] for r in results], "o-")
    ax[1].set_title("peak memory, process tree (MB)")
    ax[1].set_xlabel("photos")
    ax[2].plot(n, [100 * r["registered_fraction"] for r in results], "o-", label="registered %")
    if all("mesh_accuracy_m" in r for r in results):
        ax2 = ax[2].twinx()
        ax2.plot(n, [100 * r["mesh_accuracy_m"] for r in results], "s--", color="C1", label="mesh accuracy (cm)")
        ax2.set_ylabel("mesh accuracy (cm)")
    ax[2].set_title("registered photos (%)")
    ax[2].set_xlabel("photos")
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--photos", type=int, nargs="+", default=[25, 100, 300])
    ap.add_argument("--width", type=int, default=400)
    ap.add_argument("--matcher", default="retrieval")
    ap.add_argument("--until", default="mesh")
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--fresh", action="store_true", help="remove earlier workspaces first")
    ap.add_argument("--collect", action="store_true", help="only read and score the workspaces already in OUT")
    ap.add_argument(
        "--speedup", type=Path, default=None, help="a finished workspace: time its dense stage at 1 and 2 processes"
    )
    ap.add_argument(
        "--bare", action="store_true", help="time each reconstruct against bare pycolmap SfM of the same photos"
    )
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--quality", default="draft", help="--speedup: the dense preset (draft, as the scenes above)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    if args.speedup:
        res = speedup(args.speedup, args.out, args.rounds, args.quality)
        (args.out / "speedup.json").write_text(json.dumps(res, indent=2))
        print(json.dumps(res, indent=2))
        return
    results = []
    if args.bare:
        for i in range(args.rounds):
            for n in args.photos:
                results.append(run_scene(n, args.out, args, bare_first=bool(i % 2)))
                (args.out / "scaling.json").write_text(json.dumps(results, indent=2, default=float))
        summary = {
            n: {
                k: float(np.median([r[k] for r in results if r["photos"] == n]))
                for k in ("ratio_to_bare", "cpu_ratio_to_bare", "wall_s", "cpu_s")
            }
            for n in args.photos
        }
        (args.out / "bare_summary.json").write_text(json.dumps(summary, indent=2))
        print(json.dumps(summary, indent=2))
        results = results[-len(args.photos) :]  # the plot: the last round
    else:
        for n in args.photos:
            results.append(run_scene(n, args.out, args))
            (args.out / "scaling.json").write_text(json.dumps(results, indent=2, default=float))
    plot(results, args.out / "scaling.png")
    print(f"wrote {args.out / 'scaling.json'} and {args.out / 'scaling.png'}")


if __name__ == "__main__":
    main()
