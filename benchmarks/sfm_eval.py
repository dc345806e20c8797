"""SfM benchmark: registration, reprojection error and (temple) camera errors against the ground truth.

    .venv/bin/python benchmarks/sfm_eval.py temple [--colmap-defaults] [--known-k --camera-model PINHOLE] [-w WS]
        [--refine-principal-point auto|on|off] [--distortion auto|on|off]
        [--leave-out templeSR0003.png,templeSR0007.png,...]
    .venv/bin/python benchmarks/sfm_eval.py sceaux --max-image-size 1416 [-w WS]

`--colmap-defaults` runs the mapper with COLMAP's own initial-pair / registration thresholds, to show
what occlusar's lower thresholds change. Each run uses a fresh workspace unless -w is given.
`--leave-out` (temple) takes those photos out of the finished model (poses and observations; a copy of the
workspace), tracks them as a folder of frames against the rest (`occlusar track`, the model's camera) and
compares their poses with the truth after the similarity that maps the model's scene-frame camera centres
onto the true ones: what a video tracked against the reconstruction inherits from its cameras. Not a fully
held-out test (the points were triangulated with those photos); a reconstruction without them breaks the
ring (6 of 12 register with every fourth photo left out).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from occlusar.bench.evaluate import tracking_errors
from occlusar.camera import OPENCV, Camera
from occlusar.metrics import align_similarity
from occlusar.poses_io import read_tum
from occlusar.sfm.colmap_adapter import read_model
from occlusar.sfm.distortion_select import MODES as DISTORTION_MODES
from occlusar.sfm.distortion_select import summary_text as distortion_text
from occlusar.sfm.evaluate import evaluate_against_truth, read_middlebury_par
from occlusar.sfm.intrinsics_refine import MODES as PP_MODES
from occlusar.sfm.intrinsics_refine import summary_text
from occlusar.sfm.mapping import MappingConfig
from occlusar.sfm.pipeline import SfmConfig, run_sfm
from occlusar.workspace import Workspace

DATASETS = Path(__file__).resolve().parents[2] / "shared" / "datasets"
SETS = {"temple": "temple_sparse_ring", "sceaux": "sceaux_castle"}
COLMAP_DEFAULTS = MappingConfig(init_min_num_inliers=100, init_min_tri_angle=16.0, abs_pose_min_num_inliers=30)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", choices=sorted(SETS))
    ap.add_argument("-w", "--workspace", type=Path, default=None)
    ap.add_argument("--max-image-size", type=int, default=SfmConfig.max_image_size)
    ap.add_argument("--camera-model", default="SIMPLE_RADIAL")
    ap.add_argument("--known-k", action="store_true", help="temple: give the true K (templeSR_par.txt)")
    ap.add_argument("--colmap-defaults", action="store_true", help="COLMAP's mapper thresholds")
    ap.add_argument("--refine-principal-point", choices=PP_MODES, default=MappingConfig.refine_principal_point)
    ap.add_argument("--distortion", choices=DISTORTION_MODES, default=MappingConfig.refine_distortion)
    ap.add_argument("--leave-out", default="", help="temple: comma-separated photos taken out and tracked")
    args = ap.parse_args()
    photos = DATASETS / SETS[args.dataset]
    ws_root = args.workspace or Path(tempfile.mkdtemp(prefix=f"sfm_eval_{args.dataset}_"))
    left_out = [n for n in args.leave_out.split(",") if n]
    known_k = None
    if args.known_k:
        K = read_middlebury_par(photos / "templeSR_par.txt")[1]["templeSR0001.png"]
        known_k = Camera.from_K(K, convention=OPENCV)
    mapping = COLMAP_DEFAULTS if args.colmap_defaults else MappingConfig()
    mapping = replace(mapping, refine_principal_point=args.refine_principal_point, refine_distortion=args.distortion)
    cfg = SfmConfig(
        str(photos),
        max_image_size=args.max_image_size,
        camera_model=args.camera_model,
        intrinsics=known_k,
        mapping=mapping,
    )
    t0 = time.perf_counter()
    res = run_sfm(Workspace(ws_root), cfg)
    wall = time.perf_counter() - t0
    m = res.mapping
    print(
        f"{args.dataset}: registered {m['num_registered']}/{res.num_photos}, {m['num_points']} points, "
        f"mean reprojection error {m['mean_reprojection_error_px']:.3f} px, SfM wall {wall:.1f} s "
        f"(mapper: {'COLMAP defaults' if args.colmap_defaults else 'occlusar'}, "
        f"{args.camera_model}{', known K' if known_k else ''})"
    )
    print(f"principal point ({args.refine_principal_point}): {summary_text(m.get('principal_point'))}")
    print(f"distortion ({args.distortion}): {distortion_text(m.get('distortion'))}")
    print("stage times:", ", ".join(f"{k} {v:.1f} s" for k, v in res.stage_times.items()))
    if args.dataset == "temple":
        truth, _ = read_middlebury_par(photos / "templeSR_par.txt")
        ev = evaluate_against_truth(read_model(res.sparse_dir), truth)
        print(
            f"vs ground truth: {ev['num_registered']}/{ev['num_truth']} registered, rotation error median "
            f"{ev['rotation_deg_median']:.3f} deg (mean {ev['rotation_deg_mean']:.3f}, max {ev['rotation_deg_max']:.3f}), centre error median "
            f"{ev['centre_err_median'] * 1000:.2f} mm = {ev['centre_err_rel_median'] * 100:.2f}% of the median "
            f"distance of the true cameras from their centroid (max {ev['centre_err_max'] * 1000:.2f} mm); missing: {', '.join(ev['missing']) or 'none'}"
        )
        if left_out:
            track_left_out(ws_root, photos, left_out, truth)
    print(f"workspace: {ws_root}")


def drop_images_from_model(src_dir: Path, dst_dir: Path, names: list[str]) -> None:
    """Write the model of `src_dir` to `dst_dir` without the poses and observations of images `names` (as the
    mapper leaves a photo it could not register)."""
    import pycolmap

    rec = pycolmap.Reconstruction(str(src_dir))
    for iid in [i for i in rec.reg_image_ids() if rec.images[i].name in set(names)]:
        im = rec.images[iid]
        for k, p in enumerate(im.points2D):
            if p.has_point3D():
                rec.delete_observation(iid, k)
        rec.deregister_frame(im.frame_id)
    Path(dst_dir).mkdir(parents=True, exist_ok=True)
    rec.write_binary(str(dst_dir))


def track_left_out(ws_root: Path, photos: Path, left_out: list[str], truth: dict) -> None:
    """Take `left_out` out of the workspace's models (in a copy), track them against the rest, print their
    pose errors against the truth."""
    ws = Workspace(ws_root)
    copy_root = ws_root.parent / f"{ws_root.name}_leave_out"
    frames = ws_root.parent / f"{ws_root.name}_leave_out_frames"
    shutil.rmtree(copy_root, ignore_errors=True)
    shutil.rmtree(frames, ignore_errors=True)
    shutil.copytree(ws_root, copy_root, ignore=shutil.ignore_patterns("dense*", "mesh*", "track*", "composite*"))
    copy = Workspace(copy_root)
    for src, dst in ((ws.sparse_dir, copy.sparse_dir), (ws.scene_model_dir, copy.scene_model_dir)):
        drop_images_from_model(src, dst, left_out)
    frames.mkdir()
    for n in left_out:
        shutil.copy(photos / n, frames / n)
    poses = copy_root / "left_out_poses.txt"
    subprocess.run(
        [sys.executable, "-m", "occlusar", "track", str(frames), "-w", str(copy_root), "--poses", str(poses)],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    _, wfc = read_tum(poses)
    model = read_model(copy.scene_model_dir)  # the frame the tracker's poses are in
    names = [im.name for im in model.images.values() if im.name in truth]
    s, R, t = align_similarity(
        np.array([model.image_by_name(n).center for n in names]), np.array([truth[n][:3, 3] for n in names])
    )
    order = sorted(left_out)  # frames of a folder are read in name order
    err = tracking_errors(np.asarray(wfc)[: len(order)], np.array([truth[n] for n in order]), (s, R, t))
    rots = [r for r in err["rotation_error_deg_per_frame"] if r is not None]
    print(
        f"left out, tracked: {len(rots)}/{len(order)} posed, rotation error median "
        f"{np.median(rots) if rots else float('nan'):.3f} deg (mean {np.mean(rots) if rots else float('nan'):.3f}; "
        + ", ".join(
            f"{n} {'lost' if r is None else f'{r:.3f}'}" for n, r in zip(order, err["rotation_error_deg_per_frame"])
        )
        + ")"
    )


if __name__ == "__main__":
    main()
