"""Benchmark: dense mesh accuracy on a synthetic scene against its true surface.

Two pose sources: `truth` (the true cameras, written as a COLMAP model: measures the dense stages alone)
and `sfm` (`occlusar reconstruct` on the photos, the mesh then aligned to the truth by a similarity fit
of the camera centres). Reports accuracy (median distance of mesh samples to the true surface),
completeness (median distance of true samples to the mesh) and precision/recall/F-score at 1, 2, 5 cm,
once against the whole true scene and once against the true surface seen by >= 2 photos, and where
completeness is lost: recall per surface (object family) and per best viewing angle (the angle between
the surface normal and the most frontal ray of the photos that see a sample).

    nice .venv/bin/python benchmarks/dense_synthetic.py --out /tmp/dense_synth [--poses truth|sfm|both]
        [--furniture] [--seed N] [--keep-scene]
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
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from occlusar.bench.harness import MemoryWatch  # noqa: E402
from occlusar.bench.runner import run_cli  # noqa: E402
from occlusar.metrics import align_similarity, mesh_metrics, recall_by_group, surface_distance  # noqa: E402
from occlusar.sfm.colmap_adapter import read_model  # noqa: E402
from occlusar.synth.generate import SynthConfig, generate_scene, read_truth  # noqa: E402
from occlusar.synth.truth_workspace import observed_truth_samples, truth_workspace, visible_points  # noqa: E402
from occlusar.view.raycast import MeshCaster  # noqa: E402
from occlusar.workspace import Workspace  # noqa: E402


def _round(d: dict) -> dict:
    return {k: round(v, 4) if isinstance(v, float) else v for k, v in d.items()}


def score(mesh, true, observed, groups=None) -> dict:
    whole = mesh_metrics(mesh, true)
    obs = mesh_metrics(mesh, true, true_points=observed)
    out = {"whole_scene": _round(whole), "observed_surface": _round(obs)}
    if groups is not None:
        pts, masks = groups
        out["observed_by_group"] = recall_by_group(surface_distance(pts, mesh), masks)
    return out


ANGLE_BINS = (0, 45, 60, 75, 90)


def observed_groups(scene: Path, cfg, true, truth, n: int = 100_000) -> tuple[np.ndarray, dict]:
    """The true samples seen by >= 2 photos (those of observed_truth_samples) and masks grouping them by
    surface family (floor, wall, box, ..., shelf, table, chair, marker) and by best viewing angle."""
    import trimesh

    from occlusar.geometry import invert
    from occlusar.synth.scene import build_scene, marker_mesh

    parts = build_scene(
        np.random.default_rng(cfg.seed), texture_px=32, room=cfg.room, furniture=cfg.furniture, relief=cfg.relief
    )
    if cfg.marker_size > 0:
        parts.append(marker_mesh(cfg.marker_size)[0])
    ends = np.cumsum([len(m.mesh.faces) for m in parts])
    assert ends[-1] == len(true.faces), "the truth mesh is not the concatenation of the scene parts"
    pts, face = trimesh.sample.sample_surface(true, n, seed=np.random.default_rng(0))  # as observed_truth_samples
    pts = np.asarray(pts, float)
    normal = np.asarray(true.face_normals)[face]
    count, best_cos = np.zeros(len(pts), int), np.zeros(len(pts))
    caster = MeshCaster.from_trimesh(true)
    for w in truth.photos_world_from_cam.values():
        w = np.asarray(w, float)
        idx, _ = visible_points(pts, caster, truth.K_photos, invert(w), *truth.photo_size)
        count[idx] += 1
        ray = pts[idx] - w[:3, 3]
        cos = np.abs(np.sum(normal[idx] * ray, 1)) / np.linalg.norm(ray, axis=1)
        best_cos[idx] = np.maximum(best_cos[idx], cos)
    seen = count >= 2
    part = np.searchsorted(ends, face, side="right")
    family = np.array([m.name.split("_")[0] for m in parts])[part]
    angle = np.degrees(np.arccos(np.clip(best_cos, 0, 1)))
    masks = {f"surface {f}": family[seen] == f for f in dict.fromkeys(family[seen])}
    for lo, hi in zip(ANGLE_BINS[:-1], ANGLE_BINS[1:]):
        masks[f"best angle {lo}-{hi} deg"] = (angle[seen] >= lo) & (angle[seen] < hi)
    masks["seen by 2-3 photos"] = count[seen] <= 3
    return pts[seen], masks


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


def parse_sets(items: list[str]) -> dict:
    """KEY=VALUE options (VALUE as JSON, else a string) -> dict."""
    out = {}
    for it in items:
        k, _, v = it.partition("=")
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def dense_in_child(
    ws_root: Path, quality: str, dense_set: dict | None = None, mesh_set: dict | None = None
) -> tuple[float, float]:
    """Run the dense stages in a child process; (wall s, its peak memory MB: occlusar.bench.harness.MemoryWatch).

    dense_set / mesh_set: DenseConfig / MeshConfig fields to override (to measure an option's effect)."""
    import subprocess

    code = (
        "import dataclasses; from occlusar.workspace import Workspace; "  # noqa: UP031 - %r quotes the values
        "import occlusar.pipeline.dense as pd; q0, m0 = pd.dense_config_for_quality, pd.MeshConfig; "
        "pd.dense_config_for_quality = lambda q, **kw: q0(q, **{**kw, **%r}); "
        "pd.DenseRunConfig.mesh_config = lambda self: dataclasses.replace(m0(max_faces=self.max_faces), **%r); "
        "pd.run_dense(Workspace(%r), pd.DenseRunConfig(%r))" % (dense_set or {}, mesh_set or {}, str(ws_root), quality)
    )
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-c", code])
    with MemoryWatch(p.pid) as mem:
        p.wait()
    if p.returncode != 0:
        sys.exit(f"dense stages failed (exit {p.returncode})")
    return time.perf_counter() - t0, mem.peak_mb


def main() -> None:
    import trimesh

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/dense_synth"))
    ap.add_argument("--photos", type=int, default=24)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--quality", default="normal")
    ap.add_argument("--poses", choices=("truth", "sfm", "both"), default="both")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--furniture", action="store_true", help="the scene with thin objects (shelf, table, chair)")
    ap.add_argument("--relief", action="store_true", help="with fine relief (a carved wall panel, a bark-like trunk)")
    ap.add_argument("--room", action="store_true", help="the closed room (side walls, ceiling)")
    ap.add_argument("--keep-scene", action="store_true", help="reuse OUT/scene when it has the same config")
    ap.add_argument(
        "--dense-set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a DenseConfig field in the truth-pose run (e.g. lone_pair=false)",
    )
    ap.add_argument(
        "--mesh-set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a MeshConfig field in the truth-pose run (e.g. hole_fraction=0)",
    )
    ap.add_argument("--no-breakdown", action="store_true", help="skip the recall per surface and viewing angle")
    a = ap.parse_args()
    scene = a.out / "scene"
    for old in [p for p in a.out.iterdir() if p.name != "scene"] if a.keep_scene and a.out.is_dir() else [a.out]:
        shutil.rmtree(old) if old.is_dir() else old.unlink(missing_ok=True)
    cfg = SynthConfig(
        seed=a.seed,
        n_photos=a.photos,
        n_frames=1,
        rgbd=False,
        video_frames=False,
        photo_width=a.width,
        photo_height=a.width * 3 // 4,
        furniture=a.furniture,
        relief=a.relief,
        room=a.room,
    )
    generate_scene(scene, cfg)
    truth = read_truth(scene)
    true = trimesh.load(truth.scene_ply, process=False)
    observed = observed_truth_samples(true, truth.K_photos, truth.photo_size, truth.photos_world_from_cam)
    groups = None if a.no_breakdown else observed_groups(scene, cfg, true, truth)
    report = {
        "photos": a.photos,
        "size": list(truth.photo_size),
        "quality": a.quality,
        "seed": a.seed,
        "furniture": a.furniture,
        "relief": a.relief,
        "room": a.room,
        "dense_set": parse_sets(a.dense_set),
        "mesh_set": parse_sets(a.mesh_set),
        "observed_fraction_of_true_surface": round(len(observed) / 100_000, 4),
    }
    if a.poses in ("truth", "both"):
        ws = Workspace(a.out / "ws_truth")
        truth_workspace(scene, ws)
        wall, peak_mb = dense_in_child(ws.root, a.quality, parse_sets(a.dense_set), parse_sets(a.mesh_set))
        ws = Workspace(ws.root)
        stages = {k: v["wall_s"] for k, v in json.loads(ws.manifest_path.read_text())["stages"].items()}
        report["truth_poses"] = {
            "dense_mesh_s": round(wall, 1),
            "dense_mesh_peak_rss_mb": round(peak_mb, 1),
            "stage_s": stages,
            "mesh": ws.stage("mesh").stats,
            **score(trimesh.load(ws.scene_ply, process=False), true, observed, groups),
        }
    if a.poses in ("sfm", "both"):
        wsdir = a.out / "ws_sfm"
        out = run_cli(["reconstruct", scene / "photos", "-w", wsdir, "--quality", a.quality], a.out / "sfm.log")
        if out.status != "ok":
            report["sfm_poses"] = {"error": out.error}
        else:
            ws = Workspace(wsdir)
            mesh, align = aligned_mesh(ws, truth)
            report["sfm_poses"] = {
                "reconstruct_s": out.wall_s,
                "peak_rss_mb": out.peak_rss_mb,
                **align,
                **score(mesh, true, observed, groups),
            }
    print(json.dumps(report, indent=2))
    (a.out / "report.json").write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
