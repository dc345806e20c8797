"""Accuracy of the RGB-D path: ATE, mesh F-score and depth-based occlusion IoU on a synthetic scene,
ATE on the real TUM fr1_rpy excerpt.

    .venv/bin/python benchmarks/rgbd_eval.py synth SYNTH_DIR WORKSPACE   # SYNTH_DIR from occlusar.synth
    .venv/bin/python benchmarks/rgbd_eval.py tum TUM_DIR WORKSPACE        # e.g. ../shared/datasets/tum_fr1_rpy

synth: fuses SYNTH_DIR/rgbd (its intrinsics.json), then
  - ATE RMSE (TUM definition: camera centres, rigid alignment, nearest timestamp) vs truth/video_world_from_cam.txt
  - mesh accuracy/completeness/F-score at 1, 2, 5 cm vs truth/scene.ply, after that same rigid alignment
  - the depth-based composite of virtual/*.obj (placed in the fused frame through the FIRST frame's true pose:
    no alignment to the truth beyond where frame 0 was) vs truth/masks: pooled IoU and mean per-frame IoU.
Pass --generate N to first write a Kinect-noise synthetic scene with N frames into SYNTH_DIR.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from occlusar.geometry import invert, se3  # noqa: E402
from occlusar.metrics import ate_by_time  # noqa: E402
from occlusar.poses_io import read_tum  # noqa: E402
from occlusar.rgbd.fuse import FuseConfig, run_fuse  # noqa: E402
from occlusar.workspace import Workspace  # noqa: E402


def _fuse(rgbd: Path, ws_dir: Path, **kw):
    ws = Workspace(ws_dir)
    res = run_fuse(ws, FuseConfig(rgbd=rgbd, **kw), force=True)
    return ws, res


def _ate(ws: Workspace, gt_path: Path) -> tuple[dict, np.ndarray, np.ndarray]:
    te, Pe = read_tum(ws.trajectory_path)
    tg, Pg = read_tum(gt_path)
    a = ate_by_time(te, Pe, tg, Pg)
    scalars = {k: v for k, v in a.items() if np.isscalar(v)}  # rmse_m, median_m, max_m, matched, path_length_m
    return scalars, te, Pe


def eval_synth(root: Path, ws_dir: Path, generate: int, composite: bool = True) -> dict:
    import trimesh

    from occlusar.composite.config import CompositeConfig
    from occlusar.composite.rgbd import run_rgbd_composite
    from occlusar.geometry import umeyama
    from occlusar.metrics import mask_iou, mesh_metrics, pooled_iou
    from occlusar.render.virtual import Placement

    if generate:
        from occlusar.synth.generate import SynthConfig, generate_scene

        generate_scene(
            root, SynthConfig(n_photos=0, n_frames=generate, rgbd_noise=True, video_frames=False, texture_px=512)
        )
    ws, res = _fuse(root / "rgbd", ws_dir)
    ate, te, Pe = _ate(ws, root / "truth" / "video_world_from_cam.txt")
    # mesh in the truth frame through the ATE alignment (truth ~ R fused + t)
    tg, Pg = read_tum(root / "truth" / "video_world_from_cam.txt")
    ok = np.all(np.isfinite(Pe[:, :3, 3]), axis=1)
    _, R, t = umeyama(Pe[ok, :3, 3], Pg[ok, :3, 3], with_scale=False)
    mesh = trimesh.load(str(ws.scene_ply), force="mesh", process=False)
    mesh.apply_transform(se3(R, t))
    mm = mesh_metrics(
        mesh, trimesh.load(str(root / "truth" / "scene.ply"), force="mesh", process=False), n_samples=60_000
    )
    mm_seen = seen_region_fscore(root, mesh, Pg)
    scores = {
        "fuse": res.stats,
        "ate_m": ate,
        "mesh": {k: v for k, v in mm.items() if "cm" in k or "_m" in k},
        "mesh_seen_region": mm_seen,
    }
    if not composite:
        return scores
    # composite: virtual objects (truth frame) -> fused frame via the first frame's true pose
    fused_from_truth = tuple(map(tuple, invert(Pg[0])))
    objs = sorted((root / "virtual").glob("*.obj"))
    masks = ws_dir / "masks"
    cfg = CompositeConfig(
        video=root / "rgbd",
        virtual=objs,
        output=ws_dir / "composite.mp4",
        placements=[Placement(matrix=fused_from_truth)] * len(objs),
        masks_dir=masks,
        workspace=ws.root,
        force=True,
    )
    t0 = time.perf_counter()
    comp = run_rgbd_composite(cfg)
    t_comp = time.perf_counter() - t0
    preds, trues, ious = [], [], []
    for p in sorted((root / "truth" / "masks").glob("*.png")):
        tr = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 0
        pr = cv2.imread(str(masks / p.name), cv2.IMREAD_GRAYSCALE) > 0
        preds.append(pr)
        trues.append(tr)
        if tr.any() or pr.any():
            ious.append(mask_iou(pr, tr))
    return {
        **scores,
        "occlusion_iou_pooled": pooled_iou(preds, trues),
        "occlusion_iou_mean": float(np.mean(ious)),
        "occlusion_iou_min": float(np.min(ious)),
        "composite_fps": round(len(preds) / t_comp, 2),
        "composite": comp.stats,
    }


def seen_region_fscore(root: Path, mesh_truth_frame, Pg: np.ndarray, d: float = 0.02, n: int = 60_000) -> dict:
    """Precision/recall/F at d where recall counts only true-surface samples some frame saw (truth depth).

    The whole-scene recall is bounded by what the camera path looks at; this one is not.
    """
    import trimesh

    from occlusar.geometry import project
    from occlusar.metrics import surface_distance
    from occlusar.synth.generate import read_truth, read_truth_depth

    truth = read_truth(root)
    true_mesh = trimesh.load(str(truth.scene_ply), force="mesh", process=False)
    rng = np.random.default_rng(0)
    pts, _ = trimesh.sample.sample_surface(true_mesh, n, seed=rng)
    seen = np.zeros(len(pts), bool)
    w, h = truth.video_size
    for i in range(0, len(Pg), 4):
        uv, z = project(truth.K_video, invert(Pg[i]), pts)
        u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        ok = (z > 0) & (u >= 0) & (v >= 0) & (u < w) & (v < h)
        depth = read_truth_depth(truth, i)
        ok[ok] &= np.abs(depth[v[ok], u[ok]] - z[ok]) < 0.01
        seen |= ok
    pred_pts, _ = trimesh.sample.sample_surface(mesh_truth_frame, n, seed=rng)
    precision = float(np.mean(surface_distance(np.asarray(pred_pts), true_mesh) <= d))
    recall = float(np.mean(surface_distance(np.asarray(pts[seen]), mesh_truth_frame) <= d))
    return {
        "seen_fraction_of_scene": float(seen.mean()),
        f"precision@{d * 100:g}cm": precision,
        f"recall_seen@{d * 100:g}cm": recall,
        f"fscore_seen@{d * 100:g}cm": 2 * precision * recall / (precision + recall),
    }


def eval_tum(root: Path, ws_dir: Path) -> dict:
    ws, res = _fuse(root, ws_dir)
    ate, _, _ = _ate(ws, root / "groundtruth.txt")
    return {"fuse": res.stats, "ate_m": ate}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("kind", choices=["synth", "tum"])
    ap.add_argument("data", type=Path)
    ap.add_argument("workspace", type=Path)
    ap.add_argument("--generate", type=int, default=0, help="synth: first generate a scene with N frames")
    ap.add_argument("--no-composite", action="store_true", help="synth: fuse and mesh scores only")
    a = ap.parse_args(argv)
    if a.kind == "synth":
        r = eval_synth(a.data, a.workspace, a.generate, not a.no_composite)
    else:
        r = eval_tum(a.data, a.workspace)
    r["fuse"] = {k: v for k, v in r["fuse"].items() if not k.endswith("_frames")}
    json.dump(r, sys.stdout, indent=1, default=float)
    print()


if __name__ == "__main__":
    main()
