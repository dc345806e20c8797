"""End to end on the synthetic scene: photos -> SfM -> dense mesh -> tracking -> composite -> mask IoU.

    nice .venv/bin/python benchmarks/composite_e2e.py [--scene DIR] [--work DIR] [--frames 60]
        [--quality draft|normal|high] [--video-size 1280x720]

Pooled IoU of the composite's masks against the truth masks (exact, ray-cast at pixel centres), with
(1) the reconstructed mesh and tracked poses (the real pipeline), (2) the true mesh mapped into the
reconstruction with tracked poses (isolates the mesh's share of the error), and (3) the objects drawn
with no occlusion handling (the baseline), plus true poses with either mesh (the tracker's share).

The virtual objects are defined in the synthetic world; a user places them relative to the
reconstruction instead. The evaluation therefore needs the similarity truth -> reconstruction, and its
error is the evaluation's, not the pipeline's. Default (`--align poses`): rotation fitted to the 24 SfM
photo orientations, scale and centroid from the photo centres. `--align centres` is Umeyama on the
centres alone (COLMAP's model_aligner): its rotation is ~0.05 deg less certain (centre noise over a
ring of photos), which shifts the objects ~1 px against the reconstructed scene in a 720p video. The
real pipeline is scored under both.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import time
from pathlib import Path

from occlusar.bench.harness import decode_encode
from occlusar.camera import COLMAP, parse_intrinsics

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def _masks(folder: Path):
    import cv2

    return [cv2.imread(f, cv2.IMREAD_UNCHANGED) for f in sorted(glob.glob(str(folder / "*.png")))]


def pose_displacement(poses_path: Path, true_cam_from_world: list, camera, points, size) -> dict:
    """Pose error of tracked poses against the truth, as the viewer sees it: per frame, the mean image
    displacement (px) of `points` (N, 3) (the true scene's vertices, reconstruction frame) between the
    tracked and the true pose, over the points the true pose sees in front of it and inside the frame.

    poses_path : TUM (world_from_cam, nan = lost); true_cam_from_world : one (4, 4) per frame.
    Returns mean / median / p90 over the posed frames, the per-frame list and the rotation error median.
    """
    import numpy as np

    from occlusar.geometry import invert, rotation_error_deg
    from occlusar.poses_io import read_tum

    K = camera.K_opencv
    w, h = size

    def proj(cfw):
        Xc = points @ cfw[:3, :3].T + cfw[:3, 3]
        return (Xc[:, :2] / Xc[:, 2:3]) @ K[:2, :2].T + K[:2, 2], Xc[:, 2]

    _, wfc = read_tum(poses_path)
    disp, rot = [], []
    for T, cfw_true in zip(wfc, true_cam_from_world):
        if not np.all(np.isfinite(T)):
            disp.append(float("nan"))
            continue
        cfw = invert(T)
        uv0, z0 = proj(cfw_true)
        uv1, z1 = proj(cfw)
        m = (z0 > 0) & (z1 > 0) & (uv0[:, 0] >= 0) & (uv0[:, 1] >= 0) & (uv0[:, 0] < w) & (uv0[:, 1] < h)
        disp.append(float(np.linalg.norm(uv1[m] - uv0[m], axis=1).mean()) if m.any() else float("nan"))
        rot.append(rotation_error_deg(cfw[:3, :3], cfw_true[:3, :3]))
    d = np.array(disp)
    ok = np.isfinite(d)
    if not ok.any():
        return {
            "disp_px_mean": float("nan"),
            "disp_px_median": float("nan"),
            "disp_px_p90": float("nan"),
            "rot_deg_median": float("nan"),
            "per_frame_px": disp,
        }
    return {
        "disp_px_mean": round(float(d[ok].mean()), 3),
        "disp_px_median": round(float(np.median(d[ok])), 3),
        "disp_px_p90": round(float(np.percentile(d[ok], 90)), 3),
        "rot_deg_median": round(float(np.median(rot)), 4),
        "per_frame_px": [round(x, 3) for x in disp],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", type=Path)
    ap.add_argument("--work", type=Path, default=Path("/tmp/composite_e2e"))
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--video-size", default="640x480", help="WxH of the video (the photos stay 640x480)")
    ap.add_argument("--quality", default="normal", help="dense quality (normal: `occlusar reconstruct`'s default)")
    ap.add_argument(
        "--align",
        choices=["centres", "poses"],
        default="poses",
        help="reconstruction -> truth similarity: its rotation fitted to the photo orientations, "
        "scale and centroid from the photo centres (poses), or umeyama on the photo centres "
        "alone (centres); the real pipeline is also scored under the other one",
    )
    ap.add_argument("--biases", default="", help="also sweep these relative depth biases, e.g. 0,0.01,0.02")
    ap.add_argument(
        "--ws",
        type=Path,
        help="a workspace already reconstructed from these photos (or the same "
        "scene's photos at another video size): reconstruct is skipped",
    )
    ap.add_argument("--occluder-faces", type=int, help="composite's --occluder-faces (default: its own)")
    ap.add_argument(
        "--edge-refine",
        choices=["on", "off"],
        default="on",
        help="composite's occlusion edges snapped to the frame's edges (render.edge_refine)",
    )
    ap.add_argument(
        "--poses",
        type=Path,
        help="also run reconstructed_mesh_given_poses: this TUM file of video poses in the reconstruction's frame",
    )
    ap.add_argument(
        "--lift",
        choices=["on", "off"],
        default="on",
        help="the tracker lifts features onto the scene mesh (composite's --lift/--no-lift)",
    )
    ap.add_argument(
        "--tracker-set",
        default="",
        help="TrackerConfig fields for the tracked runs, e.g. robust_px=0.5,smooth=True (Python literals)",
    )
    ap.add_argument(
        "--edge-set",
        default="",
        help="render.edge_refine.EdgeRefine fields, e.g. band_720=3,eps=1e-3 "
        "(the compositor's defaults replaced for this run)",
    )
    ap.add_argument(
        "--seed",
        type=int,
        help="OpenCV's random seed for the tracker (RANSAC), set in the thread that tracks. "
        "On the generator's 720p scenes seeds 1 and 2 gave figures byte-identical to no seed's, so there "
        "the spread over seeds does not tell a change from luck",
    )
    ap.add_argument(
        "--moving",
        choices=["auto", "on", "off"],
        default="auto",
        help="composite's --moving (the generator's static scenes have no movers: off scores the occlusion alone)",
    )
    ap.add_argument(
        "--shadows",
        choices=["on", "off"],
        default="on",
        help="composite's --shadows/--no-shadows (off with --moving off: the bare composite, whose video is "
        "reproducible byte for byte)",
    )
    ap.add_argument("--tag", default="", help="suffix of this run's output names (keeps an earlier run's masks)")
    ap.add_argument(
        "--only",
        default="",
        help="comma-separated run names (e.g. true_mesh_true_poses,reconstructed_mesh_tracked): only these",
    )
    args = ap.parse_args()

    import ast

    import numpy as np
    import trimesh

    from occlusar.composite.config import CompositeConfig
    from occlusar.composite.run import run_composite
    from occlusar.geometry import camera_center, invert, rotation_error_deg, se3, umeyama
    from occlusar.metrics import boundary_iou, flicker_rate, pooled_iou
    from occlusar.pipeline.dense import DenseRunConfig, run_dense
    from occlusar.render.virtual import Placement
    from occlusar.sfm.colmap_adapter import read_model
    from occlusar.sfm.pipeline import SfmConfig, run_sfm
    from occlusar.synth.generate import SynthConfig, generate_scene, read_truth
    from occlusar.workspace import Workspace

    tracker_set = {k: ast.literal_eval(v) for k, v in (a.split("=", 1) for a in args.tracker_set.split(",") if a)}
    if args.edge_set:
        import functools

        import occlusar.composite.frames as compositor

        edge_set = {k: ast.literal_eval(v) for k, v in (a.split("=", 1) for a in args.edge_set.split(","))}
        compositor.EdgeRefine = functools.partial(compositor.EdgeRefine, **edge_set)  # read as EdgeRefine()
    if args.seed is not None:
        import cv2

        from occlusar.track.tracker import Tracker

        process = Tracker.process

        def seeded(self, rgb):  # the tracker runs in the composite's reader thread; OpenCV's RNG is per thread
            if not getattr(self, "_seeded", False):
                cv2.setRNGSeed(args.seed)
                self._seeded = True
            return process(self, rgb)

        Tracker.process = seeded
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    scene = args.scene or work / "scene"
    times = {}
    if not (scene / "truth" / "intrinsics.json").exists():
        t = time.perf_counter()
        vw, vh = (int(v) for v in args.video_size.lower().split("x"))
        generate_scene(
            scene, SynthConfig(n_frames=args.frames, video_width=vw, video_height=vh, rgbd=False, video_frames=False)
        )
        times["generate_s"] = time.perf_counter() - t
    truth = read_truth(scene)
    ws = Workspace(args.ws or work / "ws")
    if args.ws is None:
        t = time.perf_counter()
        run_sfm(ws, SfmConfig(photos_dir=str(scene / "photos")))
        times["sfm_s"] = time.perf_counter() - t
        t = time.perf_counter()
        run_dense(ws, DenseRunConfig(quality=args.quality))
        times["dense_mesh_s"] = time.perf_counter() - t

    # similarity reconstruction -> truth: X_true = s R X_rec + t
    model = read_model(ws.scene_model_dir)  # the frame of the mesh and the tracker
    names = [im.name for im in model.images.values() if im.name in truth.photos_world_from_cam]
    rec = np.array([camera_center(model.image_by_name(n).cam_from_world) for n in names])
    tru = np.array([truth.photos_world_from_cam[n][:3, 3] for n in names])
    s, R_centres, t_centres = umeyama(rec, tru)
    # R minimising sum ||cam_from_rec R^T - cam_from_true||_F over the photos; scale and centroid from the centres
    M = sum(
        model.image_by_name(n).cam_from_world[:3, :3].T @ invert(truth.photos_world_from_cam[n])[:3, :3] for n in names
    )
    U, _, Vt = np.linalg.svd(M)
    R_poses = (U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt).T
    alignments = {"centres": (R_centres, t_centres), "poses": (R_poses, tru.mean(0) - s * R_poses @ rec.mean(0))}
    rot_change = rotation_error_deg(R_centres, R_poses)
    R, tt = alignments[args.align]
    other = "centres" if args.align == "poses" else "poses"

    def rec_from_true_of(R, tt):
        return tuple(map(tuple, np.linalg.inv(se3(s * R, tt))))

    resid = np.linalg.norm((rec @ R.T) * s + tt - tru, axis=1)
    matrix = rec_from_true_of(R, tt)
    rec_from_true = np.array(matrix)
    objs = [scene / "virtual" / "object_behind.obj", scene / "virtual" / "object_front.obj"]
    truth_mesh_rec = work / "truth_mesh_in_rec.ply"
    m = trimesh.load(truth.scene_ply, force="mesh", process=False)
    m.apply_transform(rec_from_true)
    m.export(truth_mesh_rec)

    def composite(name, placement=matrix, **kw):
        name += args.tag
        kw.setdefault("edge_refine", args.edge_refine == "on")
        kw.setdefault("moving", args.moving)
        kw.setdefault("shadows", args.shadows == "on")
        if args.occluder_faces is not None:
            kw.setdefault("occluder_faces", args.occluder_faces)
        cfg = CompositeConfig(
            video=scene / "video.mp4",
            virtual=objs,
            output=work / f"{name}.mp4",
            masks_dir=work / f"{name}_masks",
            poses_out=work / f"{name}_poses.txt",
            placements=[Placement(matrix=placement)] * 2,
            intrinsics=parse_intrinsics(scene / "truth" / "intrinsics.json", COLMAP),
            **kw,
        )
        from occlusar.track.tracker import TrackerConfig

        tcfg = TrackerConfig(lift=args.lift == "on", **tracker_set)
        cfg.workspace, cfg.force, cfg.tracker = ws.root, True, tcfg
        st = run_composite(cfg).stats
        p, tr = _masks(cfg.masks_dir), _masks(scene / "truth" / "masks")
        st["pooled_iou"], st["boundary_iou_3px"] = pooled_iou(p, tr), boundary_iou(p, tr, 3)
        st["flicker_rate"] = flicker_rate(p, tr)
        if kw.get("poses_in") is None and kw.get("occlusion", True):
            st["pose_error"] = pose_displacement(cfg.poses_out, true_cfw, video_cam, mesh_points, video_size)
        return st

    # the true video poses expressed in the reconstruction: X_rec = (1/s) R^T X_true - (1/s) R^T t
    from occlusar.geometry import apply_similarity_to_cam_from_world
    from occlusar.poses_io import write_tum

    Ri, si = R.T, 1.0 / s
    ti = -si * R.T @ tt
    true_in_rec = [
        invert(apply_similarity_to_cam_from_world(invert(T), si, Ri, ti)) for T in truth.video_world_from_cam
    ]
    true_poses = work / "true_poses_in_rec.txt"
    true_cfw = [invert(T) for T in true_in_rec]  # true_in_rec holds world_from_cam (TUM's direction)
    video_cam = parse_intrinsics(scene / "truth" / "intrinsics.json", COLMAP)
    video_size = video_cam.size
    mesh_points = np.asarray(m.vertices)  # the true scene in the reconstruction's frame
    mesh_points = mesh_points[
        np.random.default_rng(0).choice(len(mesh_points), min(20000, len(mesh_points)), replace=False)
    ]
    write_tum(true_poses, truth.video_times, true_in_rec)
    plain = decode_encode(scene / "video.mp4", work / "plain_decode_encode.mp4", "superfast")
    todo = {
        "reconstructed_mesh_true_poses": lambda: composite("rec_truepose", poses_in=true_poses),
        "true_mesh_true_poses": lambda: composite("true_truepose", poses_in=true_poses, mesh=truth_mesh_rec),
        "reconstructed_mesh_tracked": lambda: composite("rec"),
        "true_mesh_tracked": lambda: composite("truemesh", mesh=truth_mesh_rec),
        "no_occlusion_tracked": lambda: composite("plain", occlusion=False),
        f"reconstructed_mesh_tracked_{other}_alignment": lambda: composite(
            "rec_other", placement=rec_from_true_of(*alignments[other])
        ),
    }
    if args.poses is not None:
        todo["reconstructed_mesh_given_poses"] = lambda: composite("rec_given", poses_in=args.poses)
    for b in [float(x) for x in args.biases.split(",") if x]:
        todo[f"reconstructed_mesh_tracked_bias_{b}"] = lambda b=b: composite(f"rec_b{b}", depth_bias_rel=b)
    only = [x for x in args.only.split(",") if x]
    unknown = sorted(set(only) - set(todo))
    if unknown:
        raise SystemExit(f"unknown runs {unknown}; choose from {sorted(todo)}")
    runs = {k: f() for k, f in todo.items() if not only or k in only}
    registered = len(model.images)
    print(
        f"SfM: {registered} photos registered; similarity scale {s:.4f}, "
        f"photo-centre residual median {np.median(resid) * 100:.2f} cm; alignment {args.align} (the two "
        f"alignments' rotations differ by {rot_change:.3f} deg); times "
        + ", ".join(f"{k} {v:.0f}" for k, v in times.items())
    )
    print(f"plain decode+encode of the video (x264 superfast, as the composites): {plain['fps']:.1f} fps")
    for k, st in runs.items():
        print(
            f"{k}: pooled IoU {st['pooled_iou']:.4f}, boundary IoU {st['boundary_iou_3px']:.4f}, "
            f"flicker {100 * st['flicker_rate']:.3f} %, "
            f"lost {st['lost_frames']}/{st['frames']}, {st['fps']} fps = {st['fps'] / plain['fps']:.2f}x plain, "
            f"split {st['seconds']}"
            + (
                ""
                if "pose_error" not in st
                else f"; pose error: displacement mean {st['pose_error']['disp_px_mean']} px, median "
                f"{st['pose_error']['disp_px_median']}, p90 {st['pose_error']['disp_px_p90']}, rotation median "
                f"{st['pose_error']['rot_deg_median']} deg"
            )
        )
    print(json.dumps({"times": times, "plain_decode_encode": plain, **runs}, default=str))


if __name__ == "__main__":
    main()
