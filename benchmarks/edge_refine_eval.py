"""Occlusion-edge refinement variants scored offline against the generator's truth masks.

    nice .venv/bin/python benchmarks/edge_refine_eval.py dump --work W [--poses rec_poses.txt] [--mesh M]
    nice .venv/bin/python benchmarks/edge_refine_eval.py score --work W [--set radius_720=12,eps=1e-3 ...]

`W` is a `benchmarks/composite_e2e.py` work folder (W/scene, W/ws, and its runs' pose files). `dump` runs the
composite once with the given poses (default: W/rec_poses.txt, the tracked poses of its
reconstructed_mesh_tracked run) and the workspace's mesh (or `--mesh`), and saves, per frame, the patches
before edge refinement (occluded and unoccluded) with the frame under them (W/edge_dump/). `score` rebuilds
every frame's mask from those patches with no refinement, the default `EdgeRefine`, and each `--set` variant
(EdgeRefine fields, Python literals), and prints pooled and boundary IoU (3 px) against W/scene/truth/masks
(the same masks and metrics as composite_e2e.py, without re-rendering) and the refinement's time a frame
(variants timed in one run: compare them with each other, not across runs).
"""

from __future__ import annotations

import argparse
import ast
import os
import pickle
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def _rec_from_true(scene: Path, ws_root: Path):
    """The e2e's similarity reconstruction -> truth (rotation from the photo orientations, scale and centroid
    from the centres), as the 4x4 rec_from_true placement."""
    import numpy as np

    from occlusar.geometry import camera_center, invert, se3, umeyama
    from occlusar.sfm.colmap_adapter import read_model
    from occlusar.synth.generate import read_truth
    from occlusar.workspace import Workspace

    truth = read_truth(scene)
    model = read_model(Workspace(ws_root).scene_model_dir)
    names = [im.name for im in model.images.values() if im.name in truth.photos_world_from_cam]
    rec = np.array([camera_center(model.image_by_name(n).cam_from_world) for n in names])
    tru = np.array([truth.photos_world_from_cam[n][:3, 3] for n in names])
    s, _, _ = umeyama(rec, tru)
    M = sum(
        model.image_by_name(n).cam_from_world[:3, :3].T @ invert(truth.photos_world_from_cam[n])[:3, :3] for n in names
    )
    U, _, Vt = np.linalg.svd(M)
    R = (U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt).T
    tt = tru.mean(0) - s * R @ rec.mean(0)
    return np.linalg.inv(se3(s * R, tt))


def dump(work: Path, poses: Path, mesh: Path | None) -> None:
    import occlusar.composite.frames as frames
    from occlusar.camera import COLMAP, parse_intrinsics
    from occlusar.composite.config import CompositeConfig
    from occlusar.composite.run import run_composite
    from occlusar.render.virtual import Placement

    scene, out = work / "scene", work / "edge_dump"
    out.mkdir(exist_ok=True)
    matrix = tuple(map(tuple, _rec_from_true(scene, work / "ws")))
    state = {"frame": -1}
    call = frames.FrameCompositor.finish  # called once per frame, in order, where the refinement runs

    def counted(self, rgb, r, tally):
        state["frame"] += 1
        return call(self, rgb, r, tally)

    def keep(frame_rgb, occluded, unoccluded, params):
        x0, y0, x1, y1 = occluded.roi
        rec = {"frame": state["frame"], "shape": frame_rgb.shape, "guide": frame_rgb[y0:y1, x0:x1].copy()}
        rec.update(occluded=occluded, unoccluded=unoccluded)
        with open(out / f"{state['frame']:06d}_{x0}_{y0}.pkl", "wb") as f:
            pickle.dump(rec, f)
        return occluded

    frames.FrameCompositor.finish = counted
    frames.refine_patch = keep
    cfg = CompositeConfig(
        video=scene / "video.mp4",
        virtual=[scene / "virtual" / "object_behind.obj", scene / "virtual" / "object_front.obj"],
        output=work / "edge_dump.mp4",
        placements=[Placement(matrix=matrix)] * 2,
        intrinsics=parse_intrinsics(scene / "truth" / "intrinsics.json", COLMAP),
        poses_in=poses,
        workspace=work / "ws",
        mesh=mesh,
        force=True,
    )
    run_composite(cfg)
    print(f"{state['frame'] + 1} frames, patches in {out}")


def _masks(work: Path, refine):
    """Per truth frame, the composite's mask (H, W) uint8 rebuilt from the dumped patches with `refine`."""
    import glob

    import cv2
    import numpy as np

    from occlusar.render.composite import Occluded

    truth = sorted(glob.glob(str(work / "scene" / "truth" / "masks" / "*.png")))
    preds, trues, seconds = [], [], 0.0
    by_frame: dict[int, list] = {}
    for p in sorted((work / "edge_dump").glob("*.pkl")):
        with open(p, "rb") as f:
            rec = pickle.load(f)
        by_frame.setdefault(rec["frame"], []).append(rec)
    for i, t in enumerate(truth):
        true = cv2.imread(t, cv2.IMREAD_UNCHANGED)
        mask = np.zeros(true.shape, np.uint8)
        for rec in by_frame.get(i, []):
            occ, unocc = rec["occluded"], rec["unoccluded"]
            x0, y0, x1, y1 = occ.roi
            if refine is not None:
                frame = np.zeros(rec["shape"], np.uint8)
                frame[y0:y1, x0:x1] = rec["guide"]
                t0 = time.process_time()
                occ = refine(frame, occ, unocc)
                seconds += time.process_time() - t0
            assert isinstance(occ, Occluded)
            mask[y0:y1, x0:x1][occ.alpha >= 128] = 255
        preds.append(mask)
        trues.append(true)
    return preds, trues, 1000.0 * seconds / max(len(truth), 1)


def score(work: Path, sets: list[str]) -> None:
    from occlusar.metrics import boundary_iou, pooled_iou
    from occlusar.render.edge_refine import EdgeRefine, refine_patch

    variants = {"off": None, "default": EdgeRefine()}
    for s in sets:
        variants[s] = EdgeRefine(**{k: ast.literal_eval(v) for k, v in (a.split("=", 1) for a in s.split(","))})
    for name, params in variants.items():
        refine = None if params is None else (lambda f, o, u, p=params: refine_patch(f, o, u, p))
        preds, trues, ms = _masks(work, refine)
        print(
            f"{name}: pooled IoU {pooled_iou(preds, trues):.4f}, boundary IoU {boundary_iou(preds, trues, 3):.4f}, "
            f"refinement {ms:.1f} ms a frame"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["dump", "score"])
    ap.add_argument("--work", type=Path, required=True, help="a composite_e2e.py work folder")
    ap.add_argument("--poses", type=Path, help="dump: TUM poses in the reconstruction [W/rec_poses.txt]")
    ap.add_argument("--mesh", type=Path, help="dump: the scene mesh [the workspace's]")
    ap.add_argument("--set", action="append", default=[], help="score: an EdgeRefine variant, e.g. radius_720=12")
    args = ap.parse_args()
    if args.what == "dump":
        dump(args.work, args.poses or args.work / "rec_poses.txt", args.mesh)
    else:
        score(args.work, args.set)


if __name__ == "__main__":
    main()
