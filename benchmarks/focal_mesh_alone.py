"""Focal length from a mesh alone on Sceaux: 2 or 3 held-out photos, without EXIF, tracked with only the mesh of
a reconstruction of the other 8.

    python benchmarks/focal_mesh_alone.py --work /tmp/focal_mesh_alone [--src SRC_TREE] [--mesh scene_textured.obj]

Builds (unless there): WORK/ws8 = `occlusar reconstruct` of the 8 other photos (`--quality draft`), WORK/ws11 =
`occlusar reconstruct --until sfm` of all 11 (the reference poses), WORK/frames3 = the held-out photos at half
size as PNG (no EXIF, so the focal length is fitted). Then `occlusar -v track FRAMES --mesh ws8/mesh/MESH` on
frames3 and on frames2 (100_7101, 100_7109), with PYTHONPATH=SRC (another tree, for a before/after in one run).
Prints the fitted focal length against ws11's camera (same SIMPLE_RADIAL model, scaled to the frames) and the
set's K.txt (no distortion: compared directly, and through the pinhole-equivalent focal length of the fitted
camera, track/focal.pinhole_equivalent_focal, the distortion-free camera closest to it over the frame), and the rotation and centre errors of the tracked frames against ws11 after the
similarity mapping ws8's camera centres onto ws11's (centre error as a share of the photo's median depth).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from occlusar.bench.evaluate import tracking_errors
from occlusar.geometry import invert
from occlusar.metrics import align_similarity
from occlusar.poses_io import read_tum
from occlusar.sfm.colmap_adapter import read_model
from occlusar.track.focal import pinhole_equivalent_focal

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "sceaux_castle"
HELD_OUT = ["100_7101.JPG", "100_7105.JPG", "100_7109.JPG"]
FOCAL_LINE = re.compile(r"estimated against the mesh: f = ([0-9.]+) px on (\d+) frames")
K1_LINE = re.compile(r"focal length estimated on \d+ frames: [0-9.]+ px \(initial [0-9.]+\), k1 (-?[0-9.]+)")


def prepare(work: Path) -> None:
    from PIL import Image

    names = sorted(p.name for p in DATA.glob("*.JPG"))
    for folder, sel in (("photos8", [n for n in names if n not in HELD_OUT]), ("photos11", names)):
        (work / folder).mkdir(parents=True, exist_ok=True)
        for n in sel:
            if not (work / folder / n).exists():
                (work / folder / n).symlink_to(DATA / n)
    for folder, sel in (("frames3", HELD_OUT), ("frames2", [HELD_OUT[0], HELD_OUT[2]])):
        (work / folder).mkdir(parents=True, exist_ok=True)
        for n in sel:
            out = work / folder / n.replace(".JPG", ".png")
            if not out.exists():
                im = Image.open(DATA / n).convert("RGB")  # PNG without EXIF: no focal length to read
                im.resize((im.width // 2, im.height // 2), Image.LANCZOS).save(out)
    occ = [sys.executable, "-m", "occlusar", "reconstruct"]
    if not (work / "ws8" / "mesh" / "scene.obj").exists():
        subprocess.run(occ + [str(work / "photos8"), "-w", str(work / "ws8"), "--quality", "draft"], check=True)
    if not (work / "ws11" / "sparse_scene").exists():
        subprocess.run(occ + [str(work / "photos11"), "-w", str(work / "ws11"), "--until", "sfm"], check=True)


def track(work: Path, frames: str, mesh: Path, src: Path, tag: str) -> dict:
    out = work / "runs" / tag
    out.mkdir(parents=True, exist_ok=True)
    poses = out / "poses.txt"
    poses.unlink(missing_ok=True)
    env = {**os.environ, "PYTHONPATH": str(src), "PYOPENGL_PLATFORM": "egl"}
    cmd = [sys.executable, "-m", "occlusar", "-v", "track", str(work / frames), "--mesh", str(mesh)]
    cmd += ["--map-dir", str(work / f"map_{mesh.stem}"), "--poses", str(poses)]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    (out / "log.txt").write_text(p.stdout + p.stderr)
    fit = FOCAL_LINE.findall(p.stdout + p.stderr)
    full, train = read_model(work / "ws11" / "sparse_scene"), read_model(work / "ws8" / "sparse_scene", points=False)
    names = sorted(f.stem + ".JPG" for f in (work / frames).iterdir())
    common = [im.name for im in train.images.values()]
    sim = align_similarity(
        np.array([train.image_by_name(n).center for n in common]),
        np.array([full.image_by_name(n).center for n in common]),
    )
    cam = full.cameras[full.image_by_name(names[0]).camera_id]
    half = DATA.joinpath(HELD_OUT[0])
    from PIL import Image

    width = Image.open(half).width // 2
    res = {
        "frames": frames,
        "tree": str(src),
        "exit": p.returncode,
        "focal_px": float(fit[-1][0]) if fit else None,
        "frames_used": int(fit[-1][1]) if fit else 0,
        "focal_ws11_px": float(cam.params[0] * width / cam.width),
        "focal_K_txt_px": float(np.loadtxt(DATA / "K.txt")[0, 0] / 2),
    }
    # K.txt gives no distortion: against it, the distortion-free camera closest to each distorting one
    size = (width, Image.open(half).height // 2)
    res["pinhole_equivalent_ws11_px"] = pinhole_equivalent_focal(res["focal_ws11_px"], float(cam.params[3]), size)
    if res["focal_px"]:
        res["focal_err_pct_ws11"] = 100 * (res["focal_px"] / res["focal_ws11_px"] - 1)
        res["focal_err_pct_K_txt"] = 100 * (res["focal_px"] / res["focal_K_txt_px"] - 1)
        k1 = K1_LINE.findall(p.stdout + p.stderr)
        if k1:
            res["k1"] = float(k1[-1])
            res["pinhole_equivalent_px"] = pinhole_equivalent_focal(res["focal_px"], res["k1"], size)
            res["pinhole_equivalent_err_pct_K_txt"] = 100 * (res["pinhole_equivalent_px"] / res["focal_K_txt_px"] - 1)
    if poses.is_file():
        _, wfc = read_tum(poses)
        err = tracking_errors(
            np.asarray(wfc)[: len(names)], np.array([invert(full.image_by_name(n).cam_from_world) for n in names]), sim
        )
        pidx = full.point_index()
        depth = []
        for n in names:
            im = full.image_by_name(n)
            X = full.points_xyz[[pidx[int(q)] for q in im.point3D_ids if q >= 0]]
            depth.append(float(np.median((X @ im.cam_from_world[:3, :3].T + im.cam_from_world[:3, 3])[:, 2])))
        res["rotation_err_deg"] = err["rotation_error_deg_per_frame"]
        res["centre_err_pct_of_depth"] = [
            None if e is None else 100 * e / d for e, d in zip(err["center_error_m_per_frame"], depth)
        ]
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/focal_mesh_alone"))
    ap.add_argument("--src", type=Path, default=Path(__file__).resolve().parents[1] / "src")
    ap.add_argument("--mesh", default="scene_textured.obj")
    a = ap.parse_args()
    prepare(a.work)
    for frames in ("frames2", "frames3"):
        r = track(a.work, frames, a.work / "ws8" / "mesh" / a.mesh, a.src, f"{a.src.parent.name}_{frames}")
        print(json.dumps(r, default=float))


if __name__ == "__main__":
    main()
