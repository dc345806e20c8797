"""Sceaux: track 3 held-out photos (as a frame folder) against a reconstruction of the other 8, and compare
their poses with a reconstruction of all 11 (after aligning 8-photo model to the 11-photo one on the 8 shared cameras).

    .venv/bin/python benchmarks/track_sceaux.py [--work /tmp/track_sceaux] [--train-ws WS] [--runs lift,no-lift] [--mesh-alone]

Builds both SfM workspaces with pycolmap (defaults, single camera) unless they exist (or --train-ws names the
8-photo one), then runs `occlusar track`, once per `--runs` entry (`--lift` / `--no-lift`: lifting needs the
workspace's mesh, so give an `occlusar reconstruct` workspace with --train-ws to compare them).
Prints rotation error (deg) and centre error relative to the distance to the facade (median depth of the
11-photo model's points seen by that camera).

`--mesh-alone`: `occlusar reconstruct` of the 8 photos (WORK/mesh_alone/ws8), then the 3 tracked with
--mesh ws8/mesh/scene.obj only and with --mesh ws8/mesh/scene_textured.obj (when reconstruct's texture stage
wrote it), intrinsics from EXIF or the set's K.txt, and, beside them, with -w ws8; scored the same way.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from occlusar.bench.evaluate import tracking_errors
from occlusar.geometry import invert
from occlusar.metrics import align_similarity
from occlusar.poses_io import read_tum
from occlusar.sfm.colmap_adapter import read_model
from occlusar.workspace import Workspace

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "sceaux_castle"
HELD_OUT = ["100_7101.JPG", "100_7105.JPG", "100_7109.JPG"]


def sfm(root: Path, names: list[str]) -> None:
    import pycolmap

    if (root / "sparse" / "cameras.bin").exists():
        return
    (root / "images").mkdir(parents=True, exist_ok=True)
    for n in names:
        shutil.copy(DATA / n, root / "images" / n)
    db = root / "database.db"
    pycolmap.extract_features(db, root / "images", camera_mode=pycolmap.CameraMode.SINGLE)
    pycolmap.match_exhaustive(db)
    recs = pycolmap.incremental_mapping(db, root / "images", root / "out")
    best = max(recs.values(), key=lambda r: r.num_reg_images())
    (root / "sparse").mkdir(exist_ok=True)
    best.write(root / "sparse")


def occlusar(*args, check: bool = True) -> float:
    """Run the CLI; wall seconds."""
    t0 = time.perf_counter()
    print("$ occlusar " + " ".join(map(str, args)), flush=True)
    subprocess.run([str(Path(sys.executable).parent / "occlusar"), *map(str, args)], check=check)
    return time.perf_counter() - t0


def mesh_alone(args) -> None:
    """--mesh-alone: 8 photos reconstructed by `occlusar reconstruct`, the other 3 tracked with its mesh alone."""
    root = args.work / "mesh_alone"
    names = sorted(p.name for p in DATA.glob("*.JPG"))
    photos8, frames, ws8, full = root / "photos8", root / "frames3", root / "ws8", root / "all11"
    for folder, sel in ((photos8, [m for m in names if m not in HELD_OUT]), (frames, HELD_OUT)):
        folder.mkdir(parents=True, exist_ok=True)
        for m in sel:
            if not (folder / m).exists():
                (folder / m).symlink_to(DATA / m)
    if not Workspace(ws8).scene_obj.is_file():
        occlusar("reconstruct", photos8, "-w", ws8)
    sfm(full, names)
    m_full, m_train = read_model(full / "sparse"), read_model(Workspace(ws8).scene_model_dir)
    common = [im.name for im in m_train.images.values()]
    sim = align_similarity(
        np.array([m_train.image_by_name(m).center for m in common]),
        np.array([m_full.image_by_name(m).center for m in common]),
    )
    print(f"aligned on {len(common)} shared photos; scale {sim[0]:.4f}")
    true = np.array([invert(m_full.image_by_name(m).cam_from_world) for m in HELD_OUT])
    pidx = m_full.point_index()
    k = np.loadtxt(DATA / "K.txt")  # the set's own camera matrix (no distortion): what a user could pass
    given = ["--intrinsics", f"{k[0, 0]},{k[1, 1]},{k[0, 2]},{k[1, 2]}"]
    plain = ["--mesh", Workspace(ws8).scene_obj, "--map-dir", root / "map8"]
    runs = [("mesh alone, EXIF", plain), ("mesh alone, K.txt", plain + given)]
    textured = Workspace(ws8).mesh_dir / "scene_textured.obj"  # reconstruct's texture stage, when it ran
    if textured.is_file():
        tex = ["--mesh", textured, "--map-dir", root / "map8_textured"]
        runs += [("textured mesh alone, EXIF", tex), ("textured mesh alone, K.txt", tex + given)]
    runs.append(("workspace", ["-w", ws8]))
    for label, extra in runs:
        poses = root / f"poses3_{label.replace(' ', '_').replace(',', '').replace('.', '')}.txt"
        poses.unlink(missing_ok=True)
        wall = occlusar("track", frames, *extra, "--poses", poses, check=False)
        if not poses.is_file():
            print(f"[{label}] no frame localised")
            continue
        _, wfc = read_tum(poses)
        err = tracking_errors(np.asarray(wfc)[: len(HELD_OUT)], true, sim)
        print(f"[{label}] track wall {wall:.1f} s")
        for m, rot, cen in zip(HELD_OUT, err["rotation_error_deg_per_frame"], err["center_error_m_per_frame"]):
            im = m_full.image_by_name(m)
            if rot is None:
                print(f"[{label}] {m}: no pose")
                continue
            X = m_full.points_xyz[[pidx[int(p)] for p in im.point3D_ids if p >= 0]]
            depth = float(np.median((X @ im.cam_from_world[:3, :3].T + im.cam_from_world[:3, 3])[:, 2]))
            print(
                f"[{label}] {m}: rotation error {rot:.3f} deg, centre error {cen:.4f} = "
                f"{100 * cen / depth:.2f} % of the distance to the facade ({depth:.2f})",
                flush=True,
            )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", type=Path, default=Path("/tmp/track_sceaux"))
    ap.add_argument(
        "--train-ws",
        type=Path,
        help="an existing workspace of the 8 photos (e.g. made by "
        "`occlusar reconstruct`) instead of building one with pycolmap",
    )
    ap.add_argument("--runs", default="lift", help="comma-separated: lift, no-lift")
    ap.add_argument(
        "--mesh-alone",
        action="store_true",
        help="instead: `occlusar reconstruct` of the 8 photos, then track the 3 with its mesh alone (--mesh)",
    )
    args = ap.parse_args()
    if args.mesh_alone:
        return mesh_alone(args)
    names = sorted(p.name for p in DATA.glob("*.JPG"))
    full, train, frames = args.work / "all11", args.train_ws or args.work / "train8", args.work / "frames3"
    sfm(full, names)
    if args.train_ws is None:
        sfm(train, [n for n in names if n not in HELD_OUT])
    frames.mkdir(parents=True, exist_ok=True)
    for n in HELD_OUT:
        if not (frames / n).exists():
            (frames / n).symlink_to(DATA / n)
    for run in args.runs.split(","):
        poses = args.work / f"poses3_{run}.txt"
        subprocess.run(
            [
                str(Path(sys.executable).parent / "occlusar"),
                "-q",
                "track",
                str(frames),
                "-w",
                str(train),
                "--poses",
                str(poses),
                f"--{run}",
            ],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        print(f"--{run}:")
        score(full, train, poses)


def score(full: Path, train: Path, poses: Path) -> None:
    _, wfc = read_tum(poses)
    m_full, m_train = read_model(full / "sparse"), read_model(Workspace(train).scene_model_dir)
    common = [im.name for im in m_train.images.values()]
    c_est = np.array([m_train.image_by_name(n).center for n in common])
    c_true = np.array([m_full.image_by_name(n).center for n in common])
    s, R, t = align_similarity(c_est, c_true)
    pidx = m_full.point_index()
    print(f"aligned on {len(common)} shared photos; scale {s:.4f}")
    true = np.array([invert(m_full.image_by_name(n).cam_from_world) for n in HELD_OUT])
    err = tracking_errors(np.asarray(wfc)[: len(HELD_OUT)], true, (s, R, t))
    for n, rot, cen in zip(HELD_OUT, err["rotation_error_deg_per_frame"], err["center_error_m_per_frame"]):
        im = m_full.image_by_name(n)
        if rot is None:
            print(f"{n}: no pose")
            continue
        X = m_full.points_xyz[[pidx[int(p)] for p in im.point3D_ids if p >= 0]]
        depth = float(np.median((X @ im.cam_from_world[:3, :3].T + im.cam_from_world[:3, 3])[:, 2]))
        print(
            f"{n}: rotation error {rot:.3f} deg, centre error {cen:.4f} = {100 * cen / depth:.2f} % "
            f"of the distance to the facade ({depth:.2f})"
        )


if __name__ == "__main__":
    main()
