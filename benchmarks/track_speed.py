"""Tracking speed on a 720p video: frames per second of tracking alone beside merely decoding the video.

    .venv/bin/python benchmarks/track_speed.py [--work /tmp/track_speed] [--frames 150] [--width 1280 --height 720]
        [--variants default,no-lift,klt640] [--repeat 2]

The generator (occlusar.synth) renders the scene's photos and a 720p video; the tracking map is built from the
photos with exact depth (truth mesh rendered), so the figure measures the tracker, not the reconstruction.
Prints decode fps, decode+track fps, tracking-alone fps and the ratio, plus pose accuracy as a sanity check,
for each variant of the tracker (interleaved runs, the median kept): `default` (lifting onto the true mesh),
`no-lift`, `kltN` (KLT on the frame downscaled to N px, refined at full size; `klt0`: full size throughout),
`winN` (KLT window N px), `refreshN` (SIFT re-anchoring every N frames), the last three with lifting on, or
any TrackerConfig fields joined by `+` (`klt_levels=2+refresh_every=30`); and the tracker's own split (klt,
pnp, sift, lift) with the counts of SIFT refreshes and relocalisations.
"""

from __future__ import annotations

import argparse
import ast
import os
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from occlusar.bench.harness import median_interleaved  # noqa: E402
from occlusar.bench.truth_map import truth_tracking_map  # noqa: E402


def main() -> None:
    from occlusar.camera import Camera
    from occlusar.synth.generate import SynthConfig, generate_scene
    from occlusar.track import Tracker
    from occlusar.video_io import open_frames

    ap = argparse.ArgumentParser()
    ap.add_argument("--work", type=Path, default=Path("/tmp/track_speed"))
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--variants", default="default,no-lift")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument(
        "--clock",
        choices=["wall", "cpu"],
        default="wall",
        help="cpu: every timer reads the process's CPU time (all its threads): steadier than wall time on a "
        "loaded machine; figures are then CPU ms per frame",
    )
    ap.add_argument(
        "--seeds",
        type=int,
        default=0,
        help="run every variant with OpenCV's and C's RNG (RANSAC, FLANN) seeded 0..N-1, interleaved, and print the medians "
        "over the seeds: the pose error's spread over seeds tells a change from luck",
    )
    args = ap.parse_args()
    if args.clock == "cpu":
        time.perf_counter = time.process_time  # the tracker's own step timers too
    scene = args.work / "scene"
    if not (scene / "truth" / "intrinsics.json").exists():
        generate_scene(
            scene,
            SynthConfig(
                n_frames=args.frames, video_width=args.width, video_height=args.height, rgbd=False, video_frames=False
            ),
        )
    tmap, truth = truth_tracking_map(scene)
    src = open_frames(scene / "video.mp4")
    Kv = truth.K_video

    t0 = time.perf_counter()
    n_dec = sum(1 for _ in src.frames())
    t_dec = time.perf_counter() - t0

    import trimesh

    from occlusar.track import TrackerConfig
    from occlusar.view.raycast import MeshCaster

    mesh = trimesh.load(truth.scene_ply, force="mesh")

    def run(name: str) -> dict:
        if "=" in name:  # TrackerConfig fields, e.g. klt_back_levels=0+refresh_every=30
            fields = {k: ast.literal_eval(v) for k, v in (a.split("=", 1) for a in name.split("+"))}
            cfg = TrackerConfig(**fields)
        else:
            cfg = TrackerConfig(
                lift=name != "no-lift",
                klt_max_side=int(name[3:]) if name.startswith("klt") else TrackerConfig.klt_max_side,
                klt_win=int(name[3:]) if name.startswith("win") else TrackerConfig.klt_win,
                refresh_every=int(name[7:]) if name.startswith("refresh") else TrackerConfig.refresh_every,
            )
        tracker = Tracker(
            tmap,
            Camera.from_K(Kv, src.width, src.height),
            cfg,
            mesh=(lambda: MeshCaster.from_trimesh(mesh)) if cfg.lift else None,
        )
        _ = tracker.matcher  # build the descriptor index outside the timed loop (done once per map)
        poses, t_track = [], 0.0
        t0 = time.perf_counter()
        for _, _, rgb in src.frames():
            t1 = time.perf_counter()
            poses.append(tracker.process(rgb))
            t_track += time.perf_counter() - t1
        return {
            "track_s": t_track,
            "run": (
                poses,
                time.perf_counter() - t0,
                t_track,
                {**tracker.seconds, **{f"n_{k}": v for k, v in tracker.counts.items()}},
                tracker.n_promoted,
            ),
        }

    if args.seeds:
        return seeded(run, args.variants.split(","), args.seeds, truth)
    best = {
        name: r["run"]
        for name, r in median_interleaved(
            {name: (lambda name=name: run(name)) for name in args.variants.split(",")}, args.repeat, key="track_s"
        ).items()
    }
    print(f"video {src.width}x{src.height}, {n_dec} frames; map {len(tmap.image_names)} photos, {tmap.n_points} points")
    print(f"decode only        {n_dec / t_dec:7.1f} fps ({1000 * t_dec / n_dec:.1f} ms/frame)")
    for name, (poses, t_all, t_track, sec, promoted) in best.items():
        report(name, poses, t_all, t_track, t_dec, sec, promoted, truth)


def pose_errors(poses, truth) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (deg) and position (m) errors of the posed frames against the truth."""
    from occlusar.geometry import camera_center, invert, rotation_error_deg

    rot, pos = [], []
    for fp, wfc in zip(poses, truth.video_world_from_cam):
        if fp.cam_from_world is not None:
            rot.append(rotation_error_deg(fp.cam_from_world[:3, :3], invert(wfc)[:3, :3]))
            pos.append(np.linalg.norm(camera_center(fp.cam_from_world) - wfc[:3, 3]))
    return np.array(rot), np.array(pos)


def seeded(run, variants: list[str], seeds: int, truth) -> None:
    """Every variant once per seed of OpenCV's RNG, interleaved; per run and median over seeds: tracking ms
    per frame, rotation error median and max, position error median, lost frames."""
    import ctypes

    import cv2

    libc = ctypes.CDLL(None)  # FLANN's randomised kd-trees (the map's descriptor index) draw from C's rand()
    rows: dict[str, list[tuple]] = {v: [] for v in variants}
    for seed in range(seeds):
        for v in variants:
            cv2.setRNGSeed(seed)
            libc.srand(seed)
            poses, _, t_track, sec, _ = run(v)["run"]
            rot, pos = pose_errors(poses, truth)
            lost = sum(p.cam_from_world is None for p in poses)
            row = (1000 * t_track / len(poses), np.median(rot), rot.max(), 1000 * np.median(pos), lost)
            rows[v].append(row)
            print(
                f"[{v}] seed {seed}: {row[0]:.1f} ms/frame, rotation error median {row[1]:.4f} deg (max "
                f"{row[2]:.3f}), position error median {row[3]:.2f} mm, lost {lost}, SIFT refreshes "
                f"{sec.get('n_refresh')}",
                flush=True,
            )
    for v, rs in rows.items():
        a = np.array(rs)
        print(
            f"[{v}] median of {seeds} seeds: {np.median(a[:, 0]):.1f} ms/frame, rotation error median "
            f"{np.median(a[:, 1]):.4f} deg (range {a[:, 1].min():.4f}-{a[:, 1].max():.4f}; max {np.median(a[:, 2]):.3f}), "
            f"position error median {np.median(a[:, 3]):.2f} mm, lost {int(a[:, 4].max())} at most"
        )


def report(name, poses, t_all, t_track, t_dec, sec, promoted, truth) -> None:
    from occlusar.geometry import camera_center, invert, rotation_error_deg

    n = len(poses)
    rot, pos = [], []
    for fp, wfc in zip(poses, truth.video_world_from_cam):
        if fp.cam_from_world is not None:
            rot.append(rotation_error_deg(fp.cam_from_world[:3, :3], invert(wfc)[:3, :3]))
            pos.append(np.linalg.norm(camera_center(fp.cam_from_world) - wfc[:3, 3]))
    st = [p.status for p in poses]
    split = ", ".join(f"{k} {v}" if k.startswith("n_") else f"{k} {1000 * v / n:.1f}" for k, v in sec.items())
    print(
        f"[{name}] decode + tracking {n / t_all:5.1f} fps; tracking alone {n / t_track:5.1f} fps "
        f"({1000 * t_track / n:.1f} ms/frame: {split}); tracking time / decode time = {t_track / t_dec:.2f}"
    )
    print(
        f"[{name}] status: tracked {st.count('tracked')}, relocalised {st.count('relocalised')}, lost "
        f"{st.count('lost')}; inliers median {np.median([p.n_inliers for p in poses]):.0f}; lifted points used "
        f"{promoted}; rotation error median {np.median(rot):.4f} deg "
        f"(max {np.max(rot):.3f}), position error median {1000 * np.median(pos):.1f} mm (max {1000 * np.max(pos):.1f})"
    )


if __name__ == "__main__":
    main()
