"""Benchmark: dense mesh accuracy on a synthetic scene against its true surface.

Two pose sources: `truth` (the true cameras, written as a COLMAP model: measures the dense stages alone)
and `sfm` (`occlusar reconstruct` on the photos, the mesh then aligned to the truth by a similarity fit
of the camera centres). Reports accuracy (median distance of mesh samples to the true surface),
completeness (median distance of true samples to the mesh) and precision/recall/F-score at 1, 2, 5 cm,
once against the whole true scene and once against the true surface seen by >= 2 photos.

    nice .venv/bin/python benchmarks/dense_synthetic.py --out /tmp/dense_synth [--poses truth|sfm|both]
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from occlusar.bench.runner import run_cli  # noqa: E402
from occlusar.synth.truth_workspace import observed_truth_samples, truth_workspace  # noqa: E402
from occlusar.metrics import align_similarity, mesh_metrics  # noqa: E402
from occlusar.sfm.colmap_adapter import read_model  # noqa: E402
from occlusar.synth.generate import SynthConfig, generate_scene, read_truth  # noqa: E402
from occlusar.workspace import Workspace  # noqa: E402


def _round(d: dict) -> dict:
    return {k: round(v, 4) if isinstance(v, float) else v for k, v in d.items()}


def score(mesh, true, observed) -> dict:
    whole = mesh_metrics(mesh, true)
    obs = mesh_metrics(mesh, true, true_points=observed)
    return {"whole_scene": _round(whole), "observed_surface": _round(obs)}


def aligned_mesh(ws: Workspace, truth):
    """The workspace mesh in the truth frame: similarity fitted on SfM vs true camera centres."""
    import trimesh

    model = read_model(ws.scene_model_dir)  # the frame of the mesh
    names = [im.name for im in model.images.values() if im.name in truth.photos_world_from_cam]
    est = np.array([model.image_by_name(n).center for n in names])
    tru = np.array([truth.photos_world_from_cam[n][:3, 3] for n in names])
    s, R, t = align_similarity(est, tru)
    mesh = trimesh.load(ws.scene_ply, process=False)
    mesh.vertices = s * np.asarray(mesh.vertices) @ R.T + t
    resid = np.linalg.norm(s * est @ R.T + t - tru, axis=1)
    return mesh, {"registered": len(names), "centre_residual_median_m": round(float(np.median(resid)), 4)}


def dense_in_child(ws_root: Path, quality: str) -> tuple[float, float]:
    """Run the dense stages in a child process; (wall s, peak RSS MB of that process alone)."""
    import subprocess

    code = ("import sys; sys.path.insert(0, %r); from occlusar.workspace import Workspace; "
            "from occlusar.pipeline.dense import run_dense; run_dense(Workspace(%r), %r)"
            % (str(ROOT / "src"), str(ws_root), quality))
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-c", code])
    _, status, usage = os.wait4(p.pid, 0)
    if status != 0:
        sys.exit(f"dense stages failed (status {status})")
    return time.perf_counter() - t0, usage.ru_maxrss / 1024.0


def main() -> None:
    import trimesh

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/dense_synth"))
    ap.add_argument("--photos", type=int, default=24)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--quality", default="normal")
    ap.add_argument("--poses", choices=("truth", "sfm", "both"), default="both")
    a = ap.parse_args()
    shutil.rmtree(a.out, ignore_errors=True)
    scene = a.out / "scene"
    generate_scene(scene, SynthConfig(n_photos=a.photos, n_frames=1, rgbd=False, video_frames=False,
                                      photo_width=a.width, photo_height=a.width * 3 // 4))
    truth = read_truth(scene)
    true = trimesh.load(truth.scene_ply, process=False)
    observed = observed_truth_samples(true, truth.K_photos, truth.photo_size, truth.photos_world_from_cam)
    report = {"photos": a.photos, "size": list(truth.photo_size), "quality": a.quality,
              "observed_fraction_of_true_surface": round(len(observed) / 100_000, 4)}
    if a.poses in ("truth", "both"):
        ws = Workspace(a.out / "ws_truth")
        truth_workspace(scene, ws)
        wall, peak_mb = dense_in_child(ws.root, a.quality)
        ws = Workspace(ws.root)
        stages = {k: v["wall_s"] for k, v in json.loads(ws.manifest_path.read_text())["stages"].items()}
        report["truth_poses"] = {"dense_mesh_s": round(wall, 1), "dense_mesh_peak_rss_mb": round(peak_mb, 1),
                                 "stage_s": stages, "mesh": ws.stage("mesh").stats,
                                 **score(trimesh.load(ws.scene_ply, process=False), true, observed)}
    if a.poses in ("sfm", "both"):
        wsdir = a.out / "ws_sfm"
        out = run_cli(["reconstruct", scene / "photos", "-w", wsdir, "--quality", a.quality], a.out / "sfm.log")
        if out.status != "ok":
            report["sfm_poses"] = {"error": out.error}
        else:
            ws = Workspace(wsdir)
            mesh, align = aligned_mesh(ws, truth)
            report["sfm_poses"] = {"reconstruct_s": out.wall_s, "peak_rss_mb": out.peak_rss_mb, **align,
                                   **score(mesh, true, observed)}
    print(json.dumps(report, indent=2))
    (a.out / "report.json").write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
