"""Synthetic: reconstruct the generator's photos, track its video with and without lifting, compare with truth.

    .venv/bin/python benchmarks/track_synth.py [--work /tmp/track_synth] [--frames 120] [--path sweep|close-up]
        [--smooth] [--only lift|no-lift] [--mesh-alone [--intrinsics true|estimate]]

Steps: `occlusar.synth.generate_scene` (unless WORK/scene exists), `occlusar reconstruct WORK/scene/photos`,
then `occlusar track WORK/scene/video.mp4 --intrinsics <true video K>` twice, `--lift` and `--no-lift` (the
generator's video has another focal length than its photos), each with `--states`. `--path close-up` moves
the video in to 0.6 m of a wall part the photos hardly cover (`occlusar.synth.camera_paths`). The
reconstruction is aligned to the truth with a similarity fitted on the photo camera centres; errors are per
video frame against truth/video_world_from_cam.txt. Camera-to-scene distance: median of the true depth
maps over the frames (the close-up's errors are also given relative to its own true depth per frame).

`--mesh-alone`: the video tracked with a mesh alone (`occlusar track VIDEO --mesh MESH`, no workspace):
(a) the true textured mesh truth/textured/scene.obj (errors in the truth frame directly), (b) the
reconstruction's mesh WS/mesh/scene.obj (vertex colours), scored after the photo-centre similarity (the
scorer's use of the workspace: the tracker never sees it). `--intrinsics estimate`: --estimate-focal.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from occlusar.bench.evaluate import tracking_errors
from occlusar.metrics import align_similarity
from occlusar.poses_io import read_tum
from occlusar.sfm.colmap_adapter import read_model
from occlusar.synth.textured import TEXTURED_DIR
from occlusar.track.states import read_states, summary_line
from occlusar.workspace import Workspace


def read_config(scene: Path) -> dict:
    import json

    return json.loads((scene / "truth" / "config.json").read_text())


def _track(exe: str, scene: Path, target: list, out: Path, intr: list, smooth: bool) -> dict:
    """`occlusar track` of the scene's video against `target` (-w WS --lift, --mesh M ...), into `out`."""
    poses, states = out / "poses.txt", out / "states.csv"
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    subprocess.run(
        [
            exe,
            "-q",
            "track",
            str(scene / "video.mp4"),
            *map(str, target),
            "--poses",
            str(poses),
            *intr,
            "--states",
            str(states),
        ]
        + (["--smooth"] if smooth else []),
        check=True,
    )
    return {
        "wall": time.perf_counter() - t0,
        "poses": poses,
        "states": [r[1] for r in read_states(states)],
        "inliers": np.array([r[2] for r in read_states(states)]),
    }


def main() -> None:
    from occlusar.synth.generate import SynthConfig, generate_scene, read_truth, read_truth_depth

    ap = argparse.ArgumentParser()
    ap.add_argument("--work", type=Path, default=Path("/tmp/track_synth"))
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--path", default="sweep", choices=["sweep", "close-up"])
    ap.add_argument("--smooth", action="store_true", help="track with --smooth")
    ap.add_argument(
        "--mesh-alone",
        action="store_true",
        help="track with a mesh alone (--mesh, no workspace): the true textured mesh and the "
        "reconstruction's mesh, instead of the workspace with --lift and --no-lift",
    )
    ap.add_argument(
        "--intrinsics",
        choices=["true", "estimate"],
        default="true",
        help="the true video K (--intrinsics) or a fit (--estimate-focal)",
    )
    ap.add_argument("--only", choices=["lift", "no-lift", "true-mesh", "reconstructed-mesh"], help="one run")
    ap.add_argument(
        "--existing",
        action="store_true",
        help="WORK/scene and WORK/ws exist already (e.g. copied from a bench run): neither generate nor reconstruct",
    )
    args = ap.parse_args()
    scene, ws = args.work / "scene", args.work / "ws"
    exe = str(Path(sys.executable).parent / "occlusar")
    if not args.existing:
        generate_scene(scene, SynthConfig(n_frames=args.frames, rgbd=False, video_path=args.path))
        subprocess.run([exe, "-q", "reconstruct", str(scene / "photos"), "-w", str(ws)], check=True)
    truth = read_truth(scene)
    K = truth.K_video
    intr = (
        ["--intrinsics", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"]
        if args.intrinsics == "true"
        else ["--estimate-focal"]
    )
    model = read_model(Workspace(ws).scene_model_dir)  # the frame the tracker works in
    names = [n for n in truth.photos_world_from_cam if any(im.name == n for im in model.images.values())]
    c_est = np.array([model.image_by_name(n).center for n in names])
    c_true = np.array([truth.photos_world_from_cam[n][:3, 3] for n in names])
    sim = align_similarity(c_est, c_true)
    n = len(truth.video_world_from_cam)
    depth = np.array([np.median(d[d > 0]) for d in (read_truth_depth(truth, i) for i in range(n))])
    dist = float(np.median(depth))
    print(
        f"path {read_config(scene).get('video_path', 'sweep')}: photos registered {len(names)}/{len(truth.photos_world_from_cam)}, similarity "
        f"scale {sim[0]:.4f}; {n} frames, camera-to-scene distance median {dist:.2f} m "
        f"(min {depth.min():.2f} m)"
    )
    identity = (1.0, np.eye(3), np.zeros(3))
    if args.mesh_alone:  # the tracker never sees the workspace; the scorer uses it for the similarity
        true_mesh = scene / "truth" / TEXTURED_DIR / "scene.obj"
        if not true_mesh.exists():
            raise SystemExit(f"{true_mesh} missing: regenerate the scene with this tree's generator")
        runs = {
            "true-mesh": (["--mesh", true_mesh, "--map-dir", args.work / "map_true"], identity),
            "reconstructed-mesh": (["--mesh", Workspace(ws).scene_obj, "--map-dir", args.work / "map_recon"], sim),
        }
    else:
        runs = {"lift": (["-w", ws, "--lift"], sim), "no-lift": (["-w", ws, "--no-lift"], sim)}
    if args.only and args.only not in runs:
        raise SystemExit(f"--only {args.only}: not a run of this mode ({', '.join(runs)})")
    per_frame = {}
    for name, (target, name_sim) in runs.items():
        if args.only and name != args.only:
            continue
        r = _track(exe, scene, target, args.work / name, intr, args.smooth)
        _, wfc = read_tum(r["poses"])
        err = tracking_errors(wfc, np.asarray(truth.video_world_from_cam), name_sim)
        rot = np.array([np.nan if v is None else v for v in err["rotation_error_deg_per_frame"]])
        pos = np.array([np.nan if v is None else v for v in err["center_error_m_per_frame"]])
        ok = np.isfinite(rot)
        rel = pos[ok] / depth[ok]  # position error relative to each frame's own scene depth
        per_frame[name] = (rot, pos / depth)
        lost = err["lost"]
        print(
            f"{name}: without pose {lost}/{n} ({100 * lost / n:.1f} %); states {summary_line(r['states'])}; "
            f"track command {r['wall']:.1f} s"
        )
        if ok.any():
            print(
                f"    rotation error deg: median {np.median(rot[ok]):.3f}, p90 {np.percentile(rot[ok], 90):.3f}, "
                f"max {rot[ok].max():.3f}"
            )
            print(
                f"    position error: median {1000 * np.median(pos[ok]):.1f} mm = "
                f"{100 * np.median(pos[ok]) / dist:.2f} % of the median distance, "
                f"{100 * np.median(rel):.2f} % of the frame's own depth (p90 {100 * np.percentile(rel, 90):.2f} %, "
                f"max {100 * rel.max():.2f} %)"
            )
        lost_at = np.flatnonzero(~ok)
        if len(lost_at):
            print(
                f"    frames without pose: {lost_at.min()}..{lost_at.max()}; median inliers "
                f"{np.median(r['inliers'][ok]):.0f}"
            )
    if len(per_frame) == 2:  # side by side on the frames both runs posed
        both = np.logical_and(*(np.isfinite(rot) for rot, _ in per_frame.values()))
        for name, (rot, rel) in per_frame.items():
            print(
                f"on the {both.sum()} frames both posed, {name}: rotation median {np.median(rot[both]):.3f} deg "
                f"(max {rot[both].max():.3f}), position median {100 * np.median(rel[both]):.2f} % of the "
                f"frame's depth (max {100 * rel[both].max():.2f} %)"
            )


if __name__ == "__main__":
    main()
