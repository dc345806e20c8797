"""Tracking with a mesh alone (`occlusar track VIDEO --mesh MESH`, no workspace), scored against truth.

    .venv/bin/python benchmarks/track_mesh.py synth [--work /tmp/track_mesh] [--frames 120] [--intrinsics true|estimate]

synth: the generator's scene (`occlusar.synth.generate_scene`, unless WORK/scene exists); its video is tracked
  (a) against the true textured mesh truth/textured/scene.obj (errors in the truth frame directly), and
  (b) against occlusar's own reconstruction's mesh WS/mesh/scene.obj (vertex colours; `occlusar reconstruct
  WORK/scene/photos -w WORK/ws` unless it exists), scored after the similarity that maps the reconstruction's
  photo centres onto the true ones (the scorer's use of the workspace: the tracker never sees it).
  Intrinsics: the true video K (`--intrinsics true`) or a fit against the mesh (`estimate`).
  Camera-to-scene distance: median of the true depth maps.
The real-photo counterpart (3 Sceaux photos tracked with a mesh alone) is `track_sceaux.py --mesh-alone`.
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

EXE = str(Path(sys.executable).parent / "occlusar")


def occlusar(*args, check: bool = True) -> float:
    """Run the CLI; wall seconds."""
    t0 = time.perf_counter()
    print("$ occlusar " + " ".join(map(str, args)), flush=True)
    subprocess.run([EXE, *map(str, args)], check=check)
    return time.perf_counter() - t0


def report(label: str, poses: Path, true_wfc: np.ndarray, sim, dist: float) -> None:
    _, wfc = read_tum(poses)
    err = tracking_errors(np.asarray(wfc), true_wfc, sim)
    n, lost = err["frames"], err["lost"]
    rot = np.array([v for v in err["rotation_error_deg_per_frame"] if v is not None])
    pos = np.array([v for v in err["center_error_m_per_frame"] if v is not None])
    print(f"[{label}] frames {n}, lost {lost} ({100 * lost / n:.1f} %)")
    if len(rot):
        print(f"[{label}] rotation error deg: median {np.median(rot):.3f}, p90 {np.percentile(rot, 90):.3f}, "
              f"max {rot.max():.3f}")
        print(f"[{label}] position error: median {np.median(pos):.4f} = {100 * np.median(pos) / dist:.2f} % of the "
              f"camera-to-scene distance ({dist:.2f}), p90 {100 * np.percentile(pos, 90) / dist:.2f} %, "
              f"max {100 * pos.max() / dist:.2f} %", flush=True)


def synth(args) -> None:
    from occlusar.synth.generate import SynthConfig, generate_scene, read_truth, read_truth_depth
    from occlusar.synth.textured import TEXTURED_DIR

    scene, ws = args.work / "scene", args.work / "ws"
    if not (scene / "truth" / "intrinsics.json").exists():
        generate_scene(scene, SynthConfig(n_frames=args.frames, rgbd=False))
    truth = read_truth(scene)
    true_mesh = scene / "truth" / TEXTURED_DIR / "scene.obj"
    if not true_mesh.exists():
        raise SystemExit(f"{true_mesh} missing: regenerate the scene with this tree's generator")
    K = truth.K_video
    intr = ["--intrinsics", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"] if args.intrinsics == "true" else (
        ["--estimate-focal"] if args.intrinsics == "estimate" else [])
    true_wfc = np.asarray(truth.video_world_from_cam)
    n = len(true_wfc)
    dist = float(np.median([np.median(d[d > 0]) for d in (read_truth_depth(truth, i)
                                                          for i in range(0, n, max(1, n // 10)))]))
    video = scene / "video.mp4"
    for mesh, label in ((true_mesh, "true textured mesh"),):
        poses = args.work / "poses_true_mesh.txt"
        wall = occlusar("track", video, "--mesh", mesh, "--map-dir", args.work / "map_true", "--poses", poses, *intr)
        print(f"[{label}] track wall {wall:.1f} s")
        report(label, poses, true_wfc, (1.0, np.eye(3), np.zeros(3)), dist)
    if not (Workspace(ws).scene_obj).is_file():
        occlusar("reconstruct", scene / "photos", "-w", ws)
    model = read_model(Workspace(ws).scene_model_dir)
    names = [m for m in truth.photos_world_from_cam if any(im.name == m for im in model.images.values())]
    c_est = np.array([model.image_by_name(m).center for m in names])
    c_true = np.array([truth.photos_world_from_cam[m][:3, 3] for m in names])
    sim = align_similarity(c_est, c_true)
    poses = args.work / "poses_recon_mesh.txt"
    label = "reconstructed mesh (vertex colours)"
    wall = occlusar("track", video, "--mesh", Workspace(ws).scene_obj, "--map-dir", args.work / "map_recon",
                    "--poses", poses, *intr)
    print(f"[{label}] track wall {wall:.1f} s; similarity scale {sim[0]:.4f} from {len(names)} photos")
    report(label, poses, true_wfc, sim, dist)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("which", choices=["synth"], help="the synthetic scene (Sceaux: track_sceaux.py --mesh-alone)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/track_mesh"))
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--intrinsics", choices=["true", "estimate"], default="true")
    args = ap.parse_args()
    synth(args)


if __name__ == "__main__":
    main()
