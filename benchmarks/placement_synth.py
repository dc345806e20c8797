"""How far from the true surface point an object placed with `--at PHOTO:u,v` stands, on synthetic scenes.

    python benchmarks/placement_synth.py SCENE:WS [SCENE:WS ...] [--photos 5] [--per-photo 12]

SCENE is an `occlusar synth` folder, WS the workspace `occlusar reconstruct SCENE/photos -w WS` made (no truth
given to it). For pixels of a few photos whose true ray meets an upward-facing surface (floor, box tops) away
from depth edges, the anchor `composite --at` computes (`composite.placement.anchor_point`: the photo's pose
and camera from the workspace, ray cast onto its mesh) is compared with the true surface point (the true
pose and K ray cast onto the true mesh). Only the scorer uses truth: the scene frame is mapped to the true
one by the similarity fitted to the photo centres (Umeyama; `--rigid`: rotation and translation only, for a
metric scene frame). Prints the 3D and vertical errors (cm).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import trimesh

from occlusar.composite.placement import anchor_point, photo_view
from occlusar.errors import InputError
from occlusar.geometry import invert, umeyama
from occlusar.render.placement import AtPixel, pixel_ray, ray_mesh_hit
from occlusar.sfm.colmap_adapter import read_model
from occlusar.synth.generate import read_truth
from occlusar.workspace import Workspace


def true_hit(tmesh, K, cam_from_world, uv):
    o, d = pixel_ray(K, cam_from_world, uv)
    h = ray_mesh_hit(tmesh.vertices, tmesh.faces, o, d)
    return None if h is None else (h[1], tmesh.face_normals[h[2]])


def flat_upward(tmesh, K, cfw, uv, step=4.0):
    """The true hit when the pixel and its 4 neighbours `step` px away hit one upward-facing plane."""
    hits = [true_hit(tmesh, K, cfw, uv + d) for d in ((0, 0), (step, 0), (-step, 0), (0, step), (0, -step))]
    if any(h is None or abs(h[1][2]) < 0.99 for h in hits):
        return None
    z = [h[0][2] for h in hits]
    return hits[0][0] if max(z) - min(z) < 1e-4 else None


def evaluate(scene: Path, ws_path: Path, n_photos: int, per_photo: int, rng, rigid: bool = False) -> dict:
    truth = read_truth(scene)
    ws = Workspace(ws_path)
    model = read_model(ws.scene_model_dir)
    mesh = trimesh.load(str(ws.scene_ply), force="mesh", process=False)
    tmesh = trimesh.load(str(truth.scene_ply), force="mesh", process=False)
    names = sorted(im.name for im in model.images.values())
    est_c = np.array([model.image_by_name(n).center for n in names])
    true_c = np.array([truth.photos_world_from_cam[n][:3, 3] for n in names])
    s, R, t = umeyama(est_c, true_c, with_scale=not rigid)  # scorer only: scene frame -> true frame
    w, h = truth.photo_size
    errs, vert, misses = [], [], 0
    for name in names[:: max(1, len(names) // n_photos)][:n_photos]:
        cfw_true = invert(truth.photos_world_from_cam[name])
        view = photo_view(ws, name, "bench")
        got = 0
        for uv in rng.uniform([0.1 * w, 0.3 * h], [0.9 * w, 0.95 * h], size=(per_photo * 8, 2)):
            if got == per_photo:
                break
            uv = np.floor(uv) + 0.5  # a pixel centre, COLMAP convention
            p_true = flat_upward(tmesh, truth.K_photos, cfw_true, uv)
            if p_true is None:
                continue
            got += 1
            try:
                p = s * R @ anchor_point(ws, AtPixel(name, tuple(uv / view.scale)), mesh) + t
            except InputError:  # a hole in the reconstructed mesh: --at refuses the pixel
                misses += 1
                continue
            errs.append(np.linalg.norm(p - p_true))
            vert.append(abs(p[2] - p_true[2]))
    e, v = np.array(errs) * 100, np.array(vert) * 100
    return {
        "scene": str(scene),
        "points": len(e),
        "no_hit": misses,
        "scale_to_truth": s,
        "centre_rms_cm": float(np.sqrt(np.mean(np.sum((s * est_c @ R.T + t - true_c) ** 2, 1)))) * 100,
        "median_cm": float(np.median(e)),
        "p90_cm": float(np.percentile(e, 90)),
        "max_cm": float(e.max()),
        "within_1cm": float(np.mean(e <= 1.0)),
        "vertical_median_cm": float(np.median(v)),
        "vertical_max_cm": float(v.max()),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("pairs", nargs="+", help="SCENE:WS")
    ap.add_argument("--photos", type=int, default=5)
    ap.add_argument("--per-photo", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--rigid",
        action="store_true",
        help="fit rotation and translation only: the scene's own scale (a marker's metres) is scored too",
    )
    a = ap.parse_args(argv)
    rng = np.random.default_rng(a.seed)
    rows = []
    for pair in a.pairs:
        scene, ws = pair.split(":", 1)
        r = evaluate(Path(scene), Path(ws), a.photos, a.per_photo, rng, a.rigid)
        rows.append(r)
        print(
            f"{r['scene']}: {r['points']} points ({r['no_hit']} pixels on holes of the mesh refused), 3D error median {r['median_cm']:.2f} cm, p90 "
            f"{r['p90_cm']:.2f}, max {r['max_cm']:.2f}, {100 * r['within_1cm']:.0f} % within 1 cm; vertical "
            f"median {r['vertical_median_cm']:.2f}, max {r['vertical_max_cm']:.2f} cm (photo centres "
            f"fit to truth: rms {r['centre_rms_cm']:.2f} cm)"
        )
    allp = sum(r["points"] for r in rows)
    if len(rows) > 1:
        print(
            f"all: {allp} points, worst scene median {max(r['median_cm'] for r in rows):.2f} cm, "
            f"worst p90 {max(r['p90_cm'] for r in rows):.2f} cm, "
            f"{100 * sum(r['within_1cm'] * r['points'] for r in rows) / allp:.1f} % within 1 cm"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
