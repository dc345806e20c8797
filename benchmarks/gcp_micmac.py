"""Ground control on MicMac's wall: the similarity alone against the control points in the bundle adjustment.

    python benchmarks/gcp_micmac.py --work /tmp/gcp_micmac [--max-image-size 1600] [--camera-model simple_radial]

1. MicMac's own solution read as bench/micmac.micmac_project: its Verif/Appuis pairs (MicMac's projections)
   and the control points' measures reprojected (pixels, stored photo); the control points triangulated with
   MicMac's cameras (the residual MicMac itself leaves).
2. `occlusar reconstruct DATA -w WS --until sfm --gcp Ground-Pts3D.xml --gcp-pixels GroundMeasure.xml`, then,
   from the same mapped model: "similarity" (the control points triangulated with the SfM cameras and the
   similarity onto them, the frame before the bundle) and "bundle" (the workspace's scene model). For each:
   focal length in full-size pixels against MicMac's, camera centres against MicMac's in the ground frame
   (no further fit), the control points' residuals (triangulated with the cameras against their positions:
   RMS over the points used in the fit, and leave-one-out: each point left out of the fit, then triangulated).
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
from occlusar.sfm.gcp import fit_ground_control, read_measures, read_points, triangulate_control, working_pixels
from occlusar.sfm.gcp_bundle import leave_one_out

DATA = Path(__file__).resolve().parents[1] / "data" / "micmac_mur_saint_martin"


def rms(v) -> float:
    return float(np.sqrt(np.mean(np.square(list(v)))))


def micmac_figures(points, measures, cams) -> dict:
    verif = []
    for p in sorted((DATA / "micmac_orientation").glob("Orientation-*.xml")):
        ter, im = verif_pairs(p)
        verif += list(np.linalg.norm(micmac_project(cams[p.name[12:-4]], ter) - im, axis=1))
    err = [
        float(np.linalg.norm(micmac_project(cams[ph], points[n])[0] - uv))
        for ph, m in measures.items()
        for n, uv in m.items()
        if n in points
    ]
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
        "residual_m": {n: float(np.linalg.norm(tri[n] - points[n])) for n in used},
        "residual_rms_m": rms(np.linalg.norm(tri[n] - points[n]) for n in used),
        "loo_m": loo,
        "loo_rms_m": rms(loo.values()),
    }


def similarity_loo(model, points, working, used) -> dict:
    tri, _, _ = triangulate_control(list(used), working, model)
    out = {}
    for n in used:
        rest = [k for k in used if k != n]
        s, R, t = umeyama(np.array([tri[k] for k in rest]), np.array([points[k] for k in rest]))
        out[n] = float(np.linalg.norm(s * R @ tri[n] + t - points[n]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/gcp_micmac"))
    ap.add_argument("--max-image-size", type=int, default=None)
    ap.add_argument("--camera-model", default=None)
    ap.add_argument("--json", type=Path, default=None)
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
    working = {}
    for ph, m in measures.items():
        i, names = infos[ph], sorted(n for n in m if n in points)
        uv = working_pixels(
            np.array([m[n] for n in names]), (i["source_width"], i["source_height"]), 8, (i["width"], i["height"])
        )
        working[ph] = dict(zip(names, uv))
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
            f"{min(r['centre_err_m'].values()) * 100:.1f}-{max(r['centre_err_m'].values()) * 100:.1f} cm from MicMac's, "
            f"control points RMS {r['residual_rms_m'] * 100:.2f} cm in the fit, {r['loo_rms_m'] * 100:.2f} cm left out"
            + (f" (the stage's own: {r['stage_loo_rms_m'] * 100:.2f} cm)" if r.get("stage_loo_rms_m") else "")
        )
    mm = out["micmac"]
    print(
        f"MicMac: Verif pairs within {mm['verif_max_px']:.1e} px; measures reprojected median "
        f"{mm['gcp_reprojection_px']['median']:.2f} px ({mm['gcp_reprojection_px']['min']:.2f}-"
        f"{mm['gcp_reprojection_px']['max']:.2f}); control points triangulated by its cameras RMS "
        f"{mm['gcp_triangulated_rms_m'] * 100:.2f} cm"
    )
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
