"""Composite speed at 720p: fps split into decode / tracking / rendering / compositing / encode, and the
ratio to a plain decode + encode of the same video; plus the mask IoU against the truth on the way.

    nice .venv/bin/python benchmarks/composite_speed.py [--frames 60] [--width 1280 --height 720]
        [--scene DIR] [--tracker [--path sweep|close-up]]

The poses and the occluder are the synthetic truth (tracking = reading a TUM line), so this times the
compositor alone; `benchmarks/composite_e2e.py` prints the same split with the reconstructed mesh and
the model tracker in the loop (the objects placed by the truth -> reconstruction alignment, which a
workspace alone does not give). Timings on a shared
2-core machine are noisy: compare the ratios printed by one run.

`--tracker` puts the model tracker in the loop instead of the poses file: its map is built from the
scene's 24 photos with the true mesh's depth (as `track_speed.py`), it lifts onto the true mesh, and the
run compares, interleaved, the composite with lifting (`tracked_lift`), without (`tracked_no_lift`) and
with the true poses (`true_poses`), each split into decode / tracking (and the tracker's own klt / pnp /
sift / lift) / rendering / compositing / encode / write_masks, beside a plain decode + encode.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import tempfile
import time
from pathlib import Path

from occlusar.bench.harness import decode_encode, median_interleaved
from occlusar.bench.truth_map import truth_tracking_map
from occlusar.camera import COLMAP, parse_intrinsics

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def ious(masks_dir: Path, truth_dir: Path) -> tuple[float, float]:
    import cv2

    from occlusar.metrics import boundary_iou, pooled_iou

    read = lambda d: [cv2.imread(f, cv2.IMREAD_UNCHANGED) for f in sorted(glob.glob(str(d / "*.png")))]
    p, t = read(masks_dir), read(truth_dir)
    return pooled_iou(p, t), boundary_iou(p, t, 3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--scene", type=Path, help="existing synthetic scene folder (default: generate one)")
    ap.add_argument("--full-frame", action="store_true", help="also time rendering the whole frame (no ROI)")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each variant, interleaved; the median is kept")
    ap.add_argument("--preset", default="superfast", help="libx264 preset of every encode, the baseline's too")
    ap.add_argument("--variants", default="depth_mask,depth_test,no_occlusion", help="composite variants to run")
    ap.add_argument("--tracker", action="store_true", help="the model tracker in the loop, with and without lifting")
    ap.add_argument("--path", default="sweep", choices=["sweep", "close-up"], help="video path of a generated scene")
    args = ap.parse_args()
    if args.tracker:
        return tracker_main(args)

    from occlusar.composite.config import CompositeConfig
    from occlusar.composite.run import run_composite
    from occlusar.render.composite import OcclusionRenderer
    from occlusar.synth.generate import SynthConfig, generate_scene
    from occlusar.workspace import Workspace

    tmp = Path(tempfile.mkdtemp(prefix="composite_bench_"))
    scene = args.scene
    if scene is None:
        scene = tmp / "scene"
        t = time.perf_counter()
        generate_scene(
            scene,
            SynthConfig(
                n_photos=2,
                n_frames=args.frames,
                video_width=args.width,
                video_height=args.height,
                rgbd=False,
                video_frames=False,
            ),
        )
        print(f"generated {args.width}x{args.height} x {args.frames} frames in {time.perf_counter() - t:.1f} s")
    video = scene / "video.mp4"

    def composite(name: str, **kw) -> dict:
        ws = Workspace(tmp / "ws")
        cfg = CompositeConfig(
            video=video,
            virtual=[scene / "virtual" / "object_behind.obj", scene / "virtual" / "object_front.obj"],
            output=tmp / f"{name}.mp4",
            masks_dir=tmp / f"{name}_masks",
            mesh=scene / "truth" / "scene.ply",
            intrinsics=parse_intrinsics(scene / "truth" / "intrinsics.json", COLMAP),
            poses_in=scene / "truth" / "video_world_from_cam.txt",
            encoder_preset=args.preset,
            workspace=ws.root,
            force=True,
            **kw,
        )
        s = run_composite(cfg).stats
        s["pooled_iou"], s["boundary_iou_3px"] = ious(cfg.masks_dir, scene / "truth" / "masks")
        return s

    variants = {
        "plain": lambda: decode_encode(video, tmp / "plain.mp4", args.preset),
        "depth_mask": lambda: composite("occ"),
        "depth_test": lambda: composite("occ2", occlusion_pass="depth-test"),
        "no_occlusion": lambda: composite("plain_overlay", occlusion=False),
    }
    keep = {"plain", *args.variants.split(",")}
    variants = {k: v for k, v in variants.items() if k in keep}
    runs = median_interleaved(variants, args.repeat, key="fps")
    plain = runs.pop("plain")
    if args.full_frame:
        orig = OcclusionRenderer.__init__

        def full(self, *a, **kw):
            orig(self, *a, **kw)
            self.margin = 10**6  # the ROI grows to the whole frame

        OcclusionRenderer.__init__ = full
        runs["depth_mask_full_frame_render"] = composite("full")
        OcclusionRenderer.__init__ = orig

    print(f"\nlibx264 preset {args.preset} (CRF 18) for every encode")
    print(
        f"plain decode+encode: {plain['fps']:.1f} fps (decode {plain['decode_s']:.2f} s, "
        f"encode {plain['encode_s']:.2f} s, {plain['frames']} frames {args.width}x{args.height})"
    )
    for name, s in runs.items():
        sec = s["seconds"]
        split = ", ".join(f"{k} {v:.2f}s ({1000 * v / s['frames']:.1f} ms/f)" for k, v in sec.items())
        print(
            f"{name}: {s['fps']:.1f} fps = {s['fps'] / plain['fps']:.2f} x plain; {split}; "
            f"ROI {100 * s['mean_roi_fraction']:.0f}% of frame; pooled IoU {s['pooled_iou']:.4f}, "
            f"boundary IoU {s['boundary_iou_3px']:.4f}"
        )
    print(json.dumps({"plain": plain, **runs}, default=str))


class _TrackerPoses:
    """The tracker as the compositor's pose source (`render.threads.PoseSource`)."""

    def __init__(self, tracker):
        self.tracker, self.frames = tracker, []

    def cam_from_world(self, i, rgb):
        fp = self.tracker.process(rgb)
        self.frames.append(fp)
        return fp.cam_from_world

    def describe_failure(self, n: int) -> str:
        return f"0/{n} frames tracked"


def tracker_main(args) -> None:
    """--tracker: composite with the tracker in the loop, with and without lifting, interleaved."""
    from occlusar.camera import Camera
    from occlusar.composite.config import CompositeConfig
    from occlusar.composite.inputs import load_objects
    from occlusar.composite.occluder import load_occluder
    from occlusar.composite.run import composite_frames
    from occlusar.synth.generate import SynthConfig, generate_scene, read_truth
    from occlusar.track.run import load_caster
    from occlusar.track.states import summary_line
    from occlusar.track.tracker import Tracker, TrackerConfig
    from occlusar.video_io import open_frames
    from occlusar.workspace import Workspace

    tmp = Path(tempfile.mkdtemp(prefix="composite_track_bench_"))
    scene = args.scene or tmp / "scene"
    t = time.perf_counter()
    if not (scene / "truth" / "stats.json").exists():  # a given finished scene is used as it is
        generate_scene(
            scene,
            SynthConfig(
                n_frames=args.frames,
                video_width=args.width,
                video_height=args.height,
                rgbd=False,
                video_frames=False,
                truth_depth=False,
                video_path=args.path,
            ),
        )
    path = json.loads((scene / "truth" / "config.json").read_text()).get("video_path", "sweep")
    print(f"scene {scene} ({read_truth(scene).video_size}, {path} path) in {time.perf_counter() - t:.1f} s")
    tmap, truth = truth_tracking_map(scene)
    video = scene / "video.mp4"
    src = open_frames(video)
    camera = Camera.from_K(truth.K_video, src.width, src.height)
    ws = Workspace(tmp / "ws")
    cfg_of = lambda name: CompositeConfig(
        video=video,
        virtual=[scene / "virtual" / "object_behind.obj", scene / "virtual" / "object_front.obj"],
        output=tmp / f"{name}.mp4",
        masks_dir=tmp / f"{name}_masks",
        mesh=truth.scene_ply,
        intrinsics=camera,
        encoder_preset=args.preset,
        poses_in=truth.scene_ply.parent / "video_world_from_cam.txt",
    )
    objects = load_objects(cfg_of("x"))
    occluder, _, _ = load_occluder(ws, truth.scene_ply, cfg_of("x").occluder_faces)

    def run(name: str, lift: bool | None) -> dict:
        cfg = cfg_of(name)
        if lift is None:
            from occlusar.composite.poses import FilePoses

            poses, tr = FilePoses(cfg.poses_in, src.count), None
        else:
            # the mesh as the pipeline reads it (track.run.make_tracker): in a background thread from the start
            tr = Tracker(
                tmap, camera, TrackerConfig(lift=lift), mesh=(lambda: load_caster(truth.scene_ply)) if lift else None
            )
            _ = tr.matcher  # the descriptor index is built once per map, outside the timed loop
            poses = _TrackerPoses(tr)
        s = composite_frames(cfg, open_frames(video), poses, camera.K_colmap, camera.dist_array, objects, occluder)
        if tr is not None:
            s["tracker"] = {k: round(v, 3) for k, v in tr.seconds.items()}
            s["states"] = summary_line([fp.state for fp in poses.frames])
            s["lifted_used"] = tr.n_promoted
            s["pose_error"] = _pose_errors(poses.frames, truth.video_world_from_cam)
        return s

    variants = {
        "plain": lambda: decode_encode(video, tmp / "plain.mp4", args.preset),
        "tracked_lift": lambda: run("lift", True),
        "tracked_no_lift": lambda: run("nolift", False),
        "true_poses": lambda: run("true", None),
    }
    runs = median_interleaved(variants, args.repeat, key="fps")
    plain = runs.pop("plain")
    print(
        f"\nlibx264 preset {args.preset}; {args.width}x{args.height}, {plain['frames']} frames; median of "
        f"{args.repeat} interleaved runs each"
    )
    print(
        f"plain decode+encode: {plain['fps']:.1f} fps (decode {1000 * plain['decode_s'] / plain['frames']:.1f} "
        f"ms/f, encode {1000 * plain['encode_s'] / plain['frames']:.1f} ms/f)"
    )
    for name, s in runs.items():
        n = s["frames"]
        split = ", ".join(f"{k} {1000 * v / n:.1f}" for k, v in s["seconds"].items())
        line = f"{name}: {s['fps']:.1f} fps = {s['fps'] / plain['fps']:.2f} x plain; ms/frame: {split}"
        if "tracker" in s:
            line += " (tracker: " + ", ".join(f"{k} {1000 * v / n:.1f}" for k, v in s["tracker"].items()) + ")"
            line += f"; {s['states']}; lifted points used {s['lifted_used']}; {s['pose_error']}"
        print(line)
    print(json.dumps({"plain": plain, **runs}, default=str))


def _pose_errors(frames, truth_wfc) -> str:
    import numpy as np

    from occlusar.geometry import camera_center, invert, rotation_error_deg

    rot, pos = [], []
    for fp, wfc in zip(frames, truth_wfc):
        if fp.cam_from_world is not None:
            rot.append(rotation_error_deg(fp.cam_from_world[:3, :3], invert(wfc)[:3, :3]))
            pos.append(np.linalg.norm(camera_center(fp.cam_from_world) - wfc[:3, 3]))
    if not rot:
        return "no pose"
    return f"rotation error median {np.median(rot):.3f} deg, position error median {1000 * np.median(pos):.1f} mm"


if __name__ == "__main__":
    main()
