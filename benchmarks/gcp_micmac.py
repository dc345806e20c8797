"""Ground control on MicMac's wall: the similarity alone against the control points in the bundle adjustment.

    python benchmarks/gcp_micmac.py --work /tmp/gcp_micmac [--max-image-size 1600] [--camera-model simple_radial]
        [--datum-sigma-cm 0.2 0.55 [--datum-runs 12]]

1. MicMac's own solution read as bench/micmac.micmac_project: its Verif/Appuis pairs (MicMac's projections)
   and the control points' measures reprojected (pixels, stored photo: as distances, and |du|, |dv| pooled
   per axis); the control points triangulated with MicMac's cameras (the residual MicMac itself leaves).
2. `occlusar reconstruct DATA -w WS --until sfm --gcp Ground-Pts3D.xml --gcp-pixels GroundMeasure.xml`, then,
   from the same mapped model: "similarity" (the control points triangulated with the SfM cameras and the
   similarity onto them, the frame before the bundle) and "bundle" (the workspace's scene model). For each:
   focal length in full-size pixels against MicMac's, camera centres against MicMac's in the ground frame
   (no further fit), the control points' residuals (triangulated with the cameras against their positions:
   RMS over the points used in the fit, and leave-one-out: each point left out of the fit, then triangulated).
3. With --datum-sigma-cm: how much the bundle's camera centres move when the control points' positions are
   perturbed by that much (per axis, seeded, --datum-runs times): what the 6 points determine of the frame.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from occlusar.bench.micmac import ground_centre_distances, micmac_project, read_micmac_cameras, verif_pairs
from occlusar.geometry import umeyama
from occlusar.sfm import colmap_adapter as colmap
from occlusar.sfm.align import split_similarity
from occlusar.sfm.frame_modes import gcp_inputs
from occlusar.sfm.gcp import fit_ground_control, read_measures, read_points, triangulate_control
from occlusar.sfm.gcp_bundle import leave_one_out
from occlusar.workspace import Workspace

DATA = Path(__file__).resolve().parents[1] / "data" / "micmac_mur_saint_martin"


def rms(v) -> float:
    return float(np.sqrt(np.mean(np.square(list(v)))))


def micmac_figures(points, measures, cams) -> dict:
    verif = []
    for p in sorted((DATA / "micmac_orientation").glob("Orientation-*.xml")):
        ter, im = verif_pairs(p)
        verif += list(np.linalg.norm(micmac_project(cams[p.name[12:-4]], ter) - im, axis=1))
    diff = np.array(
        [
            micmac_project(cams[ph], points[n])[0] - uv
            for ph, m in measures.items()
            for n, uv in m.items()
            if n in points
        ]
    )
    err = np.linalg.norm(diff, axis=1).tolist()
    axis = np.abs(diff)
    from scipy.optimize import least_squares

    tri = {}
    for n in sorted({n for m in measures.values() for n in m if n in points}):
        obs = [(cams[ph], m[n]) for ph, m in measures.items() if n in m]
        if len(obs) >= 2:
            x = least_squares(
                lambda X, o=obs: np.concatenate([micmac_project(c, X)[0] - uv for c, uv in o]), points[n]
            ).x
            tri[n] = float(np.linalg.norm(x - points[n]))
    return {
        "verif_max_px": float(max(verif)),
        "gcp_reprojection_px": {"median": float(np.median(err)), "rms": rms(err), "min": min(err), "max": max(err)},
        # |du| and |dv| pooled: the per-axis reading of the same residuals
        "gcp_reprojection_axis_px": {
            "median": float(np.median(axis)),
            "min": float(axis.min()),
            "max": float(axis.max()),
        },
        "gcp_triangulated_residual_m": tri,
        "gcp_triangulated_rms_m": rms(tri.values()),
    }


def figures(model, points, working, used, src_for_loo, cams, scale, loo) -> dict:
    tri, _, _ = triangulate_control(list(used), working, model)
    centres = {im.name: im.center for im in model.images.values()}
    return {
        "focal_full_px": float(model.cameras[min(model.cameras)].params[0] / scale),
        "camera_model": model.cameras[min(model.cameras)].model,
        "centre_err_m": ground_centre_distances(centres, {n: c.centre for n, c in cams.items()}),
        # the block's shape against its placement in the frame: residuals after the best similarity
        "centre_err_after_similarity_m": shape_residuals(centres, cams),
        "residual_m": {n: float(np.linalg.norm(tri[n] - points[n])) for n in used},
        "residual_rms_m": rms(np.linalg.norm(tri[n] - points[n]) for n in used),
        "loo_m": loo,
        "loo_rms_m": rms(loo.values()),
    }


def shape_residuals(centres, cams) -> dict:
    names = sorted(n for n in cams if n in centres)
    a, b = np.array([centres[n] for n in names]), np.array([cams[n].centre for n in names])
    s, R, t = umeyama(a, b)
    return dict(zip(names, np.linalg.norm(s * a @ R.T + t - b, axis=1).tolist()))


def similarity_loo(model, points, working, used) -> dict:
    tri, _, _ = triangulate_control(list(used), working, model)
    out = {}
    for n in used:
        rest = [k for k in used if k != n]
        s, R, t = umeyama(np.array([tri[k] for k in rest]), np.array([points[k] for k in rest]))
        out[n] = float(np.linalg.norm(s * R @ tri[n] + t - points[n]))
    return out


def datum_spread(src, points, working, used, names, sigma_m: float, runs: int) -> dict:
    """How far the bundle's camera centres move when the used control points' positions are perturbed by
    sigma_m per axis (seeded): {photo: RMS 3D distance from the mean centre over the runs}."""
    from occlusar.sfm.gcp_bundle import adjust_with_control

    rng = np.random.default_rng(0)
    centres = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(runs):
            moved = {n: p + rng.normal(0, sigma_m, 3) if n in used else p for n, p in points.items()}
            adjust_with_control(src, Path(tmp) / str(k), moved, working, used)
            m = colmap.read_model(Path(tmp) / str(k), points=False)
            centres.append([m.image_by_name(n).center for n in names])
    c = np.array(centres)
    return dict(zip(names, np.sqrt(np.mean(np.sum((c - c.mean(0)) ** 2, axis=2), axis=0)).tolist()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/gcp_micmac"))
    ap.add_argument("--max-image-size", type=int, default=None)
    ap.add_argument("--camera-model", default=None)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--datum-sigma-cm", type=float, nargs="*", default=[], help="perturb the control points by S cm")
    ap.add_argument("--datum-runs", type=int, default=12)
    a = ap.parse_args()
    points, measures = read_points(DATA / "Ground-Pts3D.xml"), read_measures(DATA / "GroundMeasure.xml")
    cams = read_micmac_cameras(DATA / "micmac_orientation")
    out = {"micmac": micmac_figures(points, measures, cams), "micmac_focal_full_px": cams[min(cams)].focal}
    ws = a.work / "ws"
    cmd = [sys.executable, "-m", "occlusar", "reconstruct", str(DATA), "-w", str(ws), "--until", "sfm"]
    cmd += ["--gcp", str(DATA / "Ground-Pts3D.xml"), "--gcp-pixels", str(DATA / "GroundMeasure.xml")]
    if a.max_image_size is not None:
        cmd += ["--max-image-size", str(a.max_image_size)]
    if a.camera_model:
        cmd += ["--camera-model", a.camera_model]
    out["command"] = " ".join(cmd[1:])
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env={**os.environ, "PYOPENGL_PLATFORM": "egl"})
    infos = {d["name"]: d for d in json.loads((ws / "images.json").read_text())}
    _, working = gcp_inputs(Workspace(ws), str(DATA / "Ground-Pts3D.xml"), str(DATA / "GroundMeasure.xml"))
    working = {ph: {n: uv for n, uv in m.items() if n in points} for ph, m in working.items()}  # as the stage reads
    scale = infos[min(infos)]["width"] / infos[min(infos)]["source_height"]  # portrait working copies of landscape
    mapped = colmap.read_model(ws / "sparse", points=False)
    fit = fit_ground_control(points, working, mapped)
    used = list(fit.used)
    with tempfile.TemporaryDirectory() as tmp:
        s, R, t = split_similarity(fit.scene_from_sfm)
        colmap.transform_model(ws / "sparse", tmp, s, R, t)
        sim = colmap.read_model(tmp, points=False)
        out["similarity"] = figures(
            sim, points, working, used, tmp, cams, scale, similarity_loo(sim, points, working, used)
        )
        loo = leave_one_out(tmp, points, working, used)
        out["datum_spread_m"] = {
            str(sig): datum_spread(tmp, points, working, used, sorted(cams), sig / 100, a.datum_runs)
            for sig in a.datum_sigma_cm
        }
    out["bundle"] = figures(
        colmap.read_model(ws / "sparse_scene", points=False), points, working, used, None, cams, scale, loo
    )
    stage = json.loads((ws / "scene_frame.json").read_text())["stats"]
    out["bundle"]["stage_loo_rms_m"] = stage.get("gcp_loo_rms")  # the alignment stage's own leave-one-out
    print(json.dumps(out, indent=1))
    for k in ("similarity", "bundle"):
        r = out[k]
        print(
            f"{k}: focal {r['focal_full_px']:.1f} px (MicMac {out['micmac_focal_full_px']:.1f}), centres "
            f"{min(r['centre_err_m'].values()) * 100:.1f}-{max(r['centre_err_m'].values()) * 100:.1f} cm from MicMac's "
            f"(after a similarity {max(r['centre_err_after_similarity_m'].values()) * 100:.2f} cm at most), "
            f"control points RMS {r['residual_rms_m'] * 100:.2f} cm in the fit, {r['loo_rms_m'] * 100:.2f} cm left out"
            + (f" (the stage's own: {r['stage_loo_rms_m'] * 100:.2f} cm)" if r.get("stage_loo_rms_m") else "")
        )
    for sig, spread in out["datum_spread_m"].items():
        print(
            f"control points moved {sig} cm per axis ({a.datum_runs} runs): the bundle's camera centres move "
            f"{min(spread.values()) * 100:.2f}-{max(spread.values()) * 100:.2f} cm (RMS)"
        )
    mm = out["micmac"]
    print(
        f"MicMac: Verif pairs within {mm['verif_max_px']:.1e} px; measures reprojected median "
        f"{mm['gcp_reprojection_px']['median']:.2f} px ({mm['gcp_reprojection_px']['min']:.2f}-"
        f"{mm['gcp_reprojection_px']['max']:.2f}; per axis median {mm['gcp_reprojection_axis_px']['median']:.2f}, "
        f"{mm['gcp_reprojection_axis_px']['min']:.2f}-{mm['gcp_reprojection_axis_px']['max']:.2f}); "
        "control points triangulated by its cameras RMS "
        f"{mm['gcp_triangulated_rms_m'] * 100:.2f} cm"
    )
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
