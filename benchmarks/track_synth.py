"""Synthetic: reconstruct the generator's photos, track its video, compare with the true video poses.

    .venv/bin/python benchmarks/track_synth.py [--work /tmp/track_synth] [--frames 120] [--smooth]

Steps: `occlusar.synth.generate_scene` (unless WORK/scene exists), `occlusar reconstruct WORK/scene/photos`,
`occlusar track WORK/scene/video.mp4 --intrinsics <true video K>` (the generator's video has another focal
length than its photos). The reconstruction is aligned to the truth with a similarity fitted on the photo
camera centres; errors are per video frame against truth/video_world_from_cam.txt. Camera-to-scene distance:
median of the true depth maps over the frames.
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
from occlusar.workspace import Workspace


def main() -> None:
    from occlusar.synth.generate import SynthConfig, generate_scene, read_truth, read_truth_depth

    ap = argparse.ArgumentParser()
    ap.add_argument("--work", type=Path, default=Path("/tmp/track_synth"))
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--smooth", action="store_true", help="track with --smooth")
    args = ap.parse_args()
    scene, ws, poses = args.work / "scene", args.work / "ws", args.work / "poses.txt"
    if not (scene / "truth" / "intrinsics.json").exists():
        generate_scene(scene, SynthConfig(n_frames=args.frames, rgbd=False))
    exe = str(Path(sys.executable).parent / "occlusar")
    subprocess.run([exe, "reconstruct", str(scene / "photos"), "-w", str(ws)], check=True)
    truth = read_truth(scene)
    K = truth.K_video
    intr = f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"
    t0 = time.perf_counter()
    subprocess.run([exe, "track", str(scene / "video.mp4"), "-w", str(ws), "--poses", str(poses),
                    "--intrinsics", intr] + (["--smooth"] if args.smooth else []), check=True)
    print(f"track command wall time {time.perf_counter() - t0:.1f} s")
    model = read_model(Workspace(ws).scene_model_dir)  # the frame the tracker works in
    names = [n for n in truth.photos_world_from_cam if any(im.name == n for im in model.images.values())]
    c_est = np.array([model.image_by_name(n).center for n in names])
    c_true = np.array([truth.photos_world_from_cam[n][:3, 3] for n in names])
    s, R, t = align_similarity(c_est, c_true)
    _, wfc = read_tum(poses)
    err = tracking_errors(wfc, np.asarray(truth.video_world_from_cam), (s, R, t))
    lost = err["lost"]
    rot = np.array([v for v in err["rotation_error_deg_per_frame"] if v is not None])
    pos = np.array([v for v in err["center_error_m_per_frame"] if v is not None])
    n = len(truth.video_world_from_cam)
    depth = []
    for i in range(0, n, max(1, n // 10)):
        d = read_truth_depth(truth, i)
        depth.append(np.median(d[d > 0]))
    dist = float(np.median(depth))
    print(f"photos registered {len(names)}/{len(truth.photos_world_from_cam)}, similarity scale {s:.4f}")
    print(f"frames {n}, without pose {lost} ({100 * lost / n:.1f} %)")
    print(f"rotation error deg: median {np.median(rot):.3f}, p90 {np.percentile(rot, 90):.3f}, max {rot.max():.3f}")
    print(f"position error: median {np.median(pos):.4f} m = {100 * np.median(pos) / dist:.2f} % of the "
          f"camera-to-scene distance ({dist:.2f} m), p90 {100 * np.percentile(pos, 90) / dist:.2f} %, "
          f"max {100 * pos.max() / dist:.2f} %")


if __name__ == "__main__":
    main()
