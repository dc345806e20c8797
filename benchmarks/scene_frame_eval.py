"""Scene-frame accuracy: upright frame + marker scale on synthetic scenes, ground control on MicMac's wall,
facade verticality and the frame step's share of the time on Sceaux.

    python benchmarks/scene_frame_eval.py synth --seeds 0 1 2 3 4 --work /tmp/frame_eval
    python benchmarks/scene_frame_eval.py micmac --work /tmp/frame_eval
    python benchmarks/scene_frame_eval.py sceaux --work /tmp/frame_eval

synth: `occlusar synth --marker-size 0.15`, then `occlusar reconstruct --until sfm --marker-size 0.15` (no truth
given). Errors are measured against the truth through the similarity truth = s R scene + t that best maps the
reconstructed camera centres onto the true ones: up error = angle between R z and the true z; scale error =
s - 1; floor height error = RMS true height of our floor plane (z = 0) over the 3 m x 3 m floor area in front
of the wall. micmac: `reconstruct --gcp Ground-Pts3D.xml --gcp-pixels GroundMeasure.xml`; control-point
residuals are those of the fit, camera centres are compared with MicMac's `Orientation-*.xml` `Centre` directly
(both in the ground frame, no further fit). sceaux: default frame; verticality = 90 deg minus the angle
between up and the normal of the largest vertical plane of the sparse points (RANSAC, 1 % of the scene size),
plus the same for the photos-only up estimate, an independent vertical from the photos' near-vertical line
segments (vanishing direction, `vertical_from_lines`) against both, and the stage's own figures (the facade's tilt before it joined
the estimate, the ground's slope from the final up).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[2] / "shared" / "datasets"
OCCLUSAR = [sys.executable, "-m", "occlusar"]


REFRESH = False
"""--refresh-frame: forget the alignment stage's record first, so a changed estimator reruns on cached SfM."""


def forget_frame(ws: Path) -> None:
    if REFRESH and (ws / "manifest.json").exists():
        from occlusar.workspace import Workspace

        Workspace(ws).invalidate(["alignment"])


def run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env={**os.environ, "PYOPENGL_PLATFORM": "egl"})
    return time.perf_counter() - t0


def alignment_record(ws: Path) -> dict:
    return json.loads((ws / "manifest.json").read_text())["stages"]["alignment"]


def scene_model(ws: Path):
    from occlusar.sfm import colmap_adapter as colmap

    return colmap.read_model(ws / "sparse_scene")


def eval_synth(seed: int, work: Path, marker: float) -> dict:
    from occlusar.geometry import umeyama

    scene, ws = work / f"synth_{seed}", work / f"ws_synth_{seed}"
    if not (scene / "truth" / "frame.json").exists():  # kept: a regenerated scene would need a new workspace
        run(
            OCCLUSAR
            + [
                "synth",
                str(scene),
                "--seed",
                str(seed),
                "--frames",
                "0",
                "--no-rgbd",
                "--no-video-frames",
                "--no-truth-depth",
                "--marker-size",
                str(marker),
            ]
        )
    forget_frame(ws)
    run(
        OCCLUSAR + ["reconstruct", str(scene / "photos"), "-w", str(ws), "--until", "sfm", "--marker-size", str(marker)]
    )
    rec = alignment_record(ws)
    model = scene_model(ws)
    truth = json.loads((scene / "truth" / "photos_world_from_cam.json").read_text())
    names = sorted(im.name for im in model.images.values())
    est = np.array([model.image_by_name(n).center for n in names])
    tru = np.array([np.array(truth[n])[:3, 3] for n in names])
    s, R, t = umeyama(est, tru)
    up_err = float(np.degrees(np.arccos(np.clip((R @ [0, 0, 1.0])[2], -1, 1))))
    g = np.linspace(-1.5, 1.5, 13)
    area = np.array([[x, y, 0.0] for x in g for y in np.linspace(-1.5, 1.2, 13)])  # true floor before the wall
    ours = (area - t) @ R / s  # into our frame, then straight down onto our floor z = 0
    ours[:, 2] = 0.0
    heights = (s * ours @ R.T + t)[:, 2]  # true height of our floor there
    return {
        "seed": seed,
        "registered": len(names),
        "source": rec["stats"].get("source"),
        "marker_photos": next(iter(rec["stats"].get("markers", {}).values()), {}).get("photos", 0),
        "up_err_deg": up_err,
        "floor_rms_cm": float(np.sqrt(np.mean(heights**2)) * 100),
        "floor_max_cm": float(np.abs(heights).max() * 100),
        "scale_err_pct": float((s - 1) * 100),
        "up_source": rec["stats"].get("up_source"),
        "floor_source": rec["stats"].get("floor_source"),
        "up_spread_deg": rec["stats"].get("up_spread_deg"),
        "frame_s": rec["wall_s"],
    }


def eval_micmac(work: Path) -> dict:
    import xml.etree.ElementTree as ET

    d = SHARED / "micmac_mur_saint_martin"
    ws = work / "ws_micmac"
    forget_frame(ws)
    run(
        OCCLUSAR
        + [
            "reconstruct",
            str(d),
            "-w",
            str(ws),
            "--until",
            "sfm",
            "--gcp",
            str(d / "Ground-Pts3D.xml"),
            "--gcp-pixels",
            str(d / "GroundMeasure.xml"),
        ]
    )
    rec = alignment_record(ws)
    model = scene_model(ws)
    centres = {}
    for p in sorted((d / "micmac_orientation").glob("Orientation-*.xml")):
        c = ET.parse(p).getroot().findtext(".//Externe/Centre")
        centres[p.name[len("Orientation-") : -len(".xml")]] = np.array([float(v) for v in c.split()])
    cam = {}
    for name, c in centres.items():
        try:
            cam[name] = float(np.linalg.norm(model.image_by_name(name).center - c) * 100)
        except KeyError:
            cam[name] = None
    st = rec["stats"]
    return {
        "registered": len(model.images),
        "gcp_used": st["gcp_used"],
        "gcp_residual_cm": {k: v * 100 for k, v in st["gcp_residuals"].items()},
        "gcp_rms_cm": st["gcp_rms"] * 100,
        "gcp_reprojection_px": st["gcp_reprojection_px"],
        "camera_centre_err_cm": cam,
        "frame_s": rec["wall_s"],
    }


def eval_sceaux(work: Path) -> dict:
    from occlusar.sfm import colmap_adapter as colmap
    from occlusar.sfm.scene_frame import ransac_plane, scene_size, up_from_cameras

    d = SHARED / "sceaux_castle"
    ws = work / "ws_sceaux"
    forget_frame(ws)
    total = run(OCCLUSAR + ["reconstruct", str(d), "-w", str(ws), "--quality", "draft", "--max-image-size", "1416"])
    m = json.loads((ws / "manifest.json").read_text())["stages"]
    stage_sum = sum(r.get("wall_s", 0.0) for r in m.values())
    rec = m["alignment"]
    sfm = colmap.read_model(ws / "sparse")
    T = np.array(json.loads((ws / "scene_frame.json").read_text())["scene_from_sfm"])
    up_sfm = T[2, :3] / np.linalg.norm(T[2, :3])  # scene z in SfM coordinates: row 2 of s R
    cfw = np.array([im.cam_from_world for im in sfm.images.values()])
    centres = np.array([im.center for im in sfm.images.values()])
    pts = sfm.points_xyz[np.asarray(sfm.points_error) <= 2.0]
    thr = 0.01 * scene_size(pts, centres)
    wall = ransac_plane(pts, thr, up_sfm, (60.0, 90.0), np.random.default_rng(0))
    photos_up = up_from_cameras(cfw).up

    def tilt(u):
        return float(abs(90.0 - np.degrees(np.arccos(np.clip(abs(u @ wall.normal), 0, 1)))))

    vertical, n_lines = vertical_from_lines(sfm, ws / "images", up_sfm)

    def angle(a, b):
        return float(np.degrees(np.arccos(np.clip(abs(a @ b), 0, 1))))

    return {
        "registered": len(sfm.images),
        "facade_inliers": int(wall.inliers.sum()),
        "points": len(pts),
        "facade_tilt_deg": tilt(up_sfm),
        "facade_tilt_photos_only_deg": tilt(photos_up),
        "line_vertical_vs_up_deg": angle(vertical, up_sfm),
        "line_vertical_vs_photos_up_deg": angle(vertical, photos_up),
        "line_vertical_facade_tilt_deg": tilt(vertical),
        "vertical_segments": n_lines,
        "up_source": rec["stats"].get("up_source"),
        "floor_source": rec["stats"].get("floor_source"),
        "up_spread_deg": rec["stats"].get("up_spread_deg"),
        "wall_tilt_before_deg": rec["stats"].get("wall_tilt_before_deg"),
        "wall_tilt_photos_deg": rec["stats"].get("wall_tilt_photos_deg"),
        "photos_sigma_towards_wall_deg": rec["stats"].get("photos_sigma_towards_wall_deg"),
        "floor_slope_deg": rec["stats"].get("floor_slope_deg"),
        "frame_s": rec["wall_s"],
        "stages_s": stage_sum,
        "process_s": total,
        "frame_share_pct": 100 * rec["wall_s"] / stage_sum,
    }


def vertical_from_lines(model, images_dir: Path, up: np.ndarray, min_len_px: float = 40.0) -> tuple[np.ndarray, int]:
    """The vertical (3,) of the photos' near-vertical line segments (OpenCV LSD), SfM frame, and how many.

    A segment's interpretation plane (through the camera centre) contains its 3D line: a vertical segment's
    plane contains the vertical, so the vertical is the direction most orthogonal to those planes' normals
    (world frame through the SfM rotations). Segments start as candidates when their plane holds `up` within
    5 deg, then 2 deg around the refitted vertical: an estimate independent of the planes and photo rolls.
    """
    import cv2

    from occlusar.sfm.triangulation import normalized_from_pixels

    lsd = cv2.createLineSegmentDetector()
    normals, weights = [], []
    for im in model.images.values():
        gray = cv2.imread(str(images_dir / im.name), cv2.IMREAD_GRAYSCALE)
        seg = lsd.detect(gray)[0]
        if seg is None:
            continue
        seg = seg.reshape(-1, 4).astype(float)
        length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
        seg = seg[length >= min_len_px]
        if not len(seg):
            continue
        cam = model.cameras[im.camera_id]
        a = normalized_from_pixels(cam, seg[:, :2] + 0.5)  # LSD: OpenCV pixel centres
        b = normalized_from_pixels(cam, seg[:, 2:] + 0.5)
        n = np.cross(np.c_[a, np.ones(len(a))], np.c_[b, np.ones(len(b))])
        n = n / np.linalg.norm(n, axis=1, keepdims=True) @ im.cam_from_world[:3, :3]  # rows: R^T n
        normals.append(n)
        weights.append(np.hypot(*(seg[:, 2:] - seg[:, :2]).T))
    n, w = np.concatenate(normals), np.concatenate(weights)
    v = np.asarray(up, float)
    for gate in (5.0, 2.0, 2.0):
        sel = np.abs(n @ v) < np.sin(np.radians(gate))
        A = (n[sel] * w[sel, None]).T @ n[sel]
        v_new = np.linalg.eigh(A)[1][:, 0]
        v = v_new if v_new @ v > 0 else -v_new
    return v, int(sel.sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["synth", "micmac", "sceaux"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--marker-size", type=float, default=0.15)
    ap.add_argument("--work", type=Path, default=Path("/tmp/scene_frame_eval"))
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--refresh-frame",
        action="store_true",
        help="rerun the alignment stage on cached workspaces (after changing the estimators)",
    )
    a = ap.parse_args()
    global REFRESH
    REFRESH = a.refresh_frame
    a.work.mkdir(parents=True, exist_ok=True)
    if a.what == "synth":
        rows = [eval_synth(s, a.work, a.marker_size) for s in a.seeds]
        keys = [
            "seed",
            "registered",
            "source",
            "marker_photos",
            "up_source",
            "floor_source",
            "up_err_deg",
            "floor_rms_cm",
            "floor_max_cm",
            "scale_err_pct",
            "frame_s",
        ]
        print("| " + " | ".join(keys) + " |\n|" + "---|" * len(keys))
        for r in rows:
            print("| " + " | ".join(f"{r[k]:.3f}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")
        for k in ("up_err_deg", "floor_rms_cm", "scale_err_pct"):
            v = np.abs([r[k] for r in rows])
            print(f"{k}: max |.| {v.max():.3f}, mean |.| {v.mean():.3f}")
        out = rows
    elif a.what == "micmac":
        out = eval_micmac(a.work)
        print(json.dumps(out, indent=1))
    else:
        out = eval_sceaux(a.work)
        print(json.dumps(out, indent=1))
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
