"""Benchmark: the whole `occlusar reconstruct` (photos through the textured mesh) on the Sceaux photos.

Reports, measured in one run: the bare pycolmap sparse SfM time on the same working images (the baseline),
the wall and CPU time (this process's descendants, the pool workers included) of one `reconstruct`
command, its ratio to the baseline, the peak memory (VmHWM) of the `reconstruct` process, per-stage times
from the manifest, the time outside every stage (interpreter start, imports, summaries), the per-view
task totals of the executor's stages, and renders the mesh from one of the cameras to a PNG (colours |
shaded) for the README. `--split` measures as the first version of this benchmark did: `reconstruct
--until sfm`, the baseline, then `reconstruct` again for the dense stages (two interpreters, and the
second one checks the SfM stages before skipping them).

    nice .venv/bin/python benchmarks/dense_sceaux.py --out /tmp/dense_sceaux [--quality normal] [--split] [--png docs/sceaux_mesh.png]
    nice .venv/bin/python benchmarks/dense_sceaux.py --out /tmp/dense_sceaux --rounds 3 [--extra --sift colmap]

`--rounds N`: N rounds of (reconstruct in a fresh workspace, bare pycolmap on its working images), the order
alternating from the second round (bare on the previous round's images first), and the medians of the
per-round ratios, with the light stage (the default last stage) and without it (the command's wall time less
the light stage's).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from occlusar.bench.harness import bare_pycolmap, become_subreaper, children_cpu_s, reap_orphans
from occlusar.bench.runner import run_cli
from occlusar.sfm.colmap_adapter import read_model
from occlusar.workspace import Workspace

ROOT = Path(__file__).resolve().parents[1]

PHOTOS = ROOT.parent / "shared" / "datasets" / "sceaux_castle"


def render_mesh(ws: Workspace, png: Path, view_index: int = 5) -> None:
    """Render ws.scene_ply from one undistorted camera: vertex colours (left) | grey shaded (right)."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import cv2
    import trimesh

    from occlusar.view.offscreen import Renderer

    model = read_model(ws.dense_sparse_dir)
    im = sorted(model.images.values(), key=lambda i: i.name)[view_index]
    cam = model.cameras[im.camera_id]
    s = 1000 / max(cam.width, cam.height)
    w, h = int(round(cam.width * s)), int(round(cam.height * s))
    K = cam.K.copy()
    K[:2] *= s
    mesh = trimesh.load(ws.scene_ply, process=False)
    grey = mesh.copy()
    grey.visual = trimesh.visual.ColorVisuals(grey, vertex_colors=np.full((len(grey.vertices), 4), 210, np.uint8))
    with Renderer(w, h) as r:
        r.add_mesh("colour", mesh)
        rgb, _ = r.render(K, im.cam_from_world, w, h, only=["colour"], flat=True)
        r.add_mesh("grey", grey, smooth=True)
        shaded, _ = r.render(K, im.cam_from_world, w, h, only=["grey"])
    photo = cv2.cvtColor(cv2.resize(cv2.imread(str(ws.dense_images_dir / im.name)), (w, h)), cv2.COLOR_BGR2RGB)
    top = np.concatenate([photo, rgb, shaded], 1)
    png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(png), cv2.cvtColor(top, cv2.COLOR_RGB2BGR))


def run_measured(args: list, log: Path) -> tuple[object, float]:
    """`occlusar ARGS` as run_cli runs it, and the CPU seconds of it and all its descendants."""
    c0 = children_cpu_s()
    out = run_cli(args, log, env={"PYTHONPATH": str(ROOT / "src")})  # this tree's occlusar
    reap_orphans()  # the workers' forkserver outlives the command by a moment
    return out, children_cpu_s() - c0


def bare_measured(ws: Workspace, out: Path) -> tuple[dict, float]:
    """The bare pycolmap baseline in this process; its result and CPU seconds (pycolmap's threads included)."""
    bare = bare_pycolmap(ws.images_dir, out / "bare", out / "bare.log")  # same working images, same run
    return bare, bare["cpu_s"]


def one_round(a, common: list, out: Path, bare_first_images: Path | None) -> dict:
    """One reconstruct command in a fresh workspace and one bare pycolmap SfM on its working images (before it
    when `bare_first_images` gives the images of an earlier round's workspace, so the two alternate)."""
    shutil.rmtree(out, ignore_errors=True)
    wsdir = out / "ws"
    bare = None
    if bare_first_images is not None:
        bare = bare_pycolmap(bare_first_images, out / "bare", out / "bare.log")
        bare_cpu = bare["cpu_s"]
    run, cpu = run_measured(common[:3] + [wsdir] + common[3:], out / "reconstruct.log")
    if run.status != "ok":
        sys.exit(f"reconstruct failed: {run.error}")
    ws = Workspace(wsdir)
    if bare is None:
        bare, bare_cpu = bare_measured(ws, out)
    stages = {k: v["wall_s"] for k, v in json.loads(ws.manifest_path.read_text())["stages"].items()}
    light = stages.get("light", 0.0)
    return {
        "order": "bare first" if bare_first_images is not None else "reconstruct first",
        "reconstruct_s": run.wall_s,
        "reconstruct_without_light_s": round(run.wall_s - light, 2),
        "bare_s": round(bare["total_s"], 2),
        "bare_split_s": {k: round(bare[k], 2) for k in ("extract_s", "match_s", "map_s")},
        "bare_registered": bare["registered"],
        "bare_reprojection_px": round(bare["mean_reprojection_error_px"], 4),
        "ratio": round(run.wall_s / bare["total_s"], 3),
        "ratio_without_light": round((run.wall_s - light) / bare["total_s"], 3),
        "reconstruct_cpu_s": round(cpu, 1),
        "bare_cpu_s": round(bare_cpu, 1),
        "cpu_ratio": round(cpu / bare_cpu, 3),
        "outside_stages_s": round(run.wall_s - sum(stages.values()), 2),
        "peak_rss_mb": run.peak_rss_mb,
        "stage_wall_s": stages,
        "registered": ws.stage("mapping").stats["num_registered"],
        "reprojection_px": round(ws.stage("mapping").stats["mean_reprojection_error_px"], 4),
        "load_average_1min": os.getloadavg()[0],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photos", type=Path, default=PHOTOS)
    ap.add_argument("--out", type=Path, default=Path("/tmp/dense_sceaux"))
    ap.add_argument("--max-image-size", type=int, default=1416)
    ap.add_argument("--quality", default="normal")
    ap.add_argument(
        "--split",
        action="store_true",
        help="reconstruct --until sfm, the baseline, then the dense "
        "stages in a second reconstruct (the first benchmark's way)",
    )
    ap.add_argument(
        "--rounds",
        type=int,
        default=1,
        help="rounds of (reconstruct, bare pycolmap), the order alternating from the second round; medians",
    )
    ap.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="further reconstruct options (last)")
    ap.add_argument("--png", type=Path, default=None)
    a = ap.parse_args()
    if not a.photos.is_dir():
        sys.exit(f"no photos at {a.photos}")
    become_subreaper()
    if a.rounds > 1:
        common = ["reconstruct", a.photos, "-w", "--max-image-size", a.max_image_size, "--quality", a.quality]
        common += a.extra
        t0, rounds, images = time.time(), [], None
        shutil.rmtree(a.out, ignore_errors=True)
        for i in range(a.rounds):
            r = one_round(a, common, a.out / f"round{i}", images if i % 2 else None)
            images = a.out / f"round{i}" / "ws" / "images"
            rounds.append(r)
            print(json.dumps(r), flush=True)
        keys = ("ratio", "ratio_without_light", "cpu_ratio", "reconstruct_s", "reconstruct_without_light_s", "bare_s")
        report = {
            "photos": str(a.photos),
            "max_image_size": a.max_image_size,
            "quality": a.quality,
            "extra": a.extra,
            "started_utc": time.strftime("%H:%M:%S", time.gmtime(t0)),
            "median": {k: float(np.median([r[k] for r in rounds])) for k in keys},
            "rounds": rounds,
        }
        (a.out / "report.json").write_text(json.dumps(report, indent=2))
        print(json.dumps(report["median"], indent=2))
        return
    shutil.rmtree(a.out, ignore_errors=True)
    wsdir = a.out / "ws"
    common = ["reconstruct", a.photos, "-w", wsdir, "--max-image-size", a.max_image_size, *a.extra]
    t0 = time.time()
    runs, cpu = {}, {}
    if a.split:
        runs["sfm"], cpu["sfm"] = run_measured(common + ["--until", "sfm"], a.out / "sfm.log")
        if runs["sfm"].status != "ok":
            sys.exit(f"reconstruct --until sfm failed: {runs['sfm'].error}")
        bare, bare_cpu = bare_measured(Workspace(wsdir), a.out)
    runs["dense"], cpu["dense"] = run_measured(common + ["--quality", a.quality], a.out / "dense.log")
    if runs["dense"].status != "ok":
        sys.exit(f"reconstruct failed: {runs['dense'].error}")
    if not a.split:
        bare, bare_cpu = bare_measured(Workspace(wsdir), a.out)
    ws = Workspace(wsdir)
    records = json.loads(ws.manifest_path.read_text())["stages"]
    stages = {k: v["wall_s"] for k, v in records.items()}
    total = sum(r.wall_s for r in runs.values())
    report = {
        "photos": str(a.photos),
        "max_image_size": a.max_image_size,
        "quality": a.quality,
        "mode": "split: --until sfm, then the dense stages" if a.split else "one reconstruct command",
        "extra": a.extra,
        "bare_pycolmap_sfm_s": round(bare["total_s"], 1),
        "bare_registered": bare["registered"],
        "bare_cpu_s": round(bare_cpu, 1),
        "reconstruct_s": {k: r.wall_s for k, r in runs.items()},
        "reconstruct_total_s": round(total, 1),
        "ratio_total_to_bare": round(total / bare["total_s"], 3),
        "reconstruct_cpu_s": round(sum(cpu.values()), 1),
        "cpu_ratio_to_bare": round(sum(cpu.values()) / bare_cpu, 3),
        "outside_stages_s": round(total - sum(stages.values()), 2),
        "peak_rss_mb": {k: r.peak_rss_mb for k, r in runs.items()},
        "stage_wall_s": stages,
        "mesh": ws.stage("mesh").stats,
        "depth": ws.stage("depth").stats,
        "depth_filter": ws.stage("depth_filter").stats,
        "load_average_1min": os.getloadavg()[0],
        "started_utc": time.strftime("%H:%M:%S", time.gmtime(t0)),
    }
    print(json.dumps(report, indent=2))
    (a.out / "report.json").write_text(json.dumps(report, indent=2))
    if a.png:
        render_mesh(ws, a.png)
        print(f"rendered {a.png}")


if __name__ == "__main__":
    main()
