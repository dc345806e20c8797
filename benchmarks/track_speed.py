"""Tracking speed on a 720p video: frames per second of tracking alone beside merely decoding the video.

    .venv/bin/python benchmarks/track_speed.py [--work /tmp/track_speed] [--frames 150] [--width 1280 --height 720]

The generator (occlusar.synth) renders the scene's photos and a 720p video; the tracking map is built from the
photos with exact depth (truth mesh rendered), so the figure measures the tracker, not the reconstruction.
Prints decode fps, decode+track fps, tracking-alone fps and the ratio, plus pose accuracy as a sanity check.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def build_map(scene: Path):
    import cv2
    import trimesh

    from occlusar.render.offscreen import Renderer
    from occlusar.synth.generate import read_truth
    from occlusar.track import map_from_views

    truth = read_truth(scene)
    w, h = truth.photo_size
    K = truth.K_photos  # COLMAP pixel convention, as the renderer takes
    views = []
    with Renderer(w, h) as r:
        r.add_mesh("scene", trimesh.load(truth.scene_ply, force="mesh"))
        for name, wfc in sorted(truth.photos_world_from_cam.items()):
            cfw = np.linalg.inv(wfc)
            rgb = cv2.imread(str(scene / "photos" / name))[..., ::-1]
            views.append({"name": name, "rgb": rgb, "depth": r.render_depth(K, cfw, w, h), "K": K,
                          "cam_from_world": cfw})
    return map_from_views(views), truth


def main() -> None:
    from occlusar.geometry import camera_center, invert, rotation_error_deg
    from occlusar.synth.generate import SynthConfig, generate_scene
    from occlusar.camera import Camera
    from occlusar.track import Tracker
    from occlusar.video_io import open_frames

    ap = argparse.ArgumentParser()
    ap.add_argument("--work", type=Path, default=Path("/tmp/track_speed"))
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    args = ap.parse_args()
    scene = args.work / "scene"
    if not (scene / "truth" / "intrinsics.json").exists():
        generate_scene(scene, SynthConfig(n_frames=args.frames, video_width=args.width, video_height=args.height,
                                          rgbd=False, video_frames=False))
    tmap, truth = build_map(scene)
    src = open_frames(scene / "video.mp4")
    Kv = truth.K_video

    t0 = time.perf_counter()
    n_dec = sum(1 for _ in src.frames())
    t_dec = time.perf_counter() - t0

    tracker = Tracker(tmap, Camera.from_K(Kv, src.width, src.height))
    _ = tracker.matcher  # build the descriptor index outside the timed loop (done once per map)
    poses, t_track = [], 0.0
    t0 = time.perf_counter()
    for _, _, rgb in src.frames():
        t1 = time.perf_counter()
        poses.append(tracker.process(rgb))
        t_track += time.perf_counter() - t1
    t_all = time.perf_counter() - t0

    n = len(poses)
    rot, pos = [], []
    for fp, wfc in zip(poses, truth.video_world_from_cam):
        if fp.cam_from_world is not None:
            rot.append(rotation_error_deg(fp.cam_from_world[:3, :3], invert(wfc)[:3, :3]))
            pos.append(np.linalg.norm(camera_center(fp.cam_from_world) - wfc[:3, 3]))
    st = [p.status for p in poses]
    print(f"video {src.width}x{src.height}, {n} frames; map {len(tmap.image_names)} photos, {tmap.n_points} points")
    print(f"decode only        {n_dec / t_dec:7.1f} fps ({1000 * t_dec / n_dec:.1f} ms/frame)")
    print(f"decode + tracking  {n / t_all:7.1f} fps")
    print(f"tracking alone     {n / t_track:7.1f} fps ({1000 * t_track / n:.1f} ms/frame); "
          f"tracking time / decode time = {t_track / t_dec:.2f}")
    print(f"status: tracked {st.count('tracked')}, relocalised {st.count('relocalised')}, lost {st.count('lost')}; "
          f"rotation error median {np.median(rot):.3f} deg, position error median {1000 * np.median(pos):.1f} mm")


if __name__ == "__main__":
    main()
