"""Checks of `occlusar reconstruct VIDEO` against a synthetic scene's truth.

    python benchmarks/video_input.py poses SCENE POSES.txt       every frame posed? rotation error per frame
    python benchmarks/video_input.py keyframes SCENE WORKSPACE    keyframes chosen; are any truly blurred?
    python benchmarks/video_input.py at SCENE WORKSPACE PHOTO:u,v  the same scene point as a keyframe pixel

`poses`: the TUM poses written by `track --poses` / `composite --poses` (world_from_cam per frame, nan = no
pose) against truth/video_world_from_cam.txt, after a similarity alignment of the camera centres
(`metrics.pose_errors`): frames posed, median / 95th percentile / max rotation error (deg); and the same after
the rotation that best aligns the orientations (the centre fit's own rotation error enters every frame alike).
`keyframes`: the workspace's keyframes.json against truth/video_blur.json (the generator's blurred frames).
`at`: the true 3D point seen at pixel (u, v) of photo PHOTO (COLMAP pixel convention), projected with the
true video poses into the workspace's keyframe that sees it nearest the image centre: an `--at` for a video
workspace that places an object where `--at PHOTO:u,v` places it in a photo workspace.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def poses(scene: Path, path: Path) -> dict:
    from occlusar.geometry import rotation_error_deg
    from occlusar.metrics import align_similarity, align_world_from_cam
    from occlusar.poses_io import read_tum
    from occlusar.synth import read_truth

    truth = read_truth(scene)
    _, est = read_tum(path)
    n = len(truth.video_world_from_cam)
    ok = [i for i in range(min(n, len(est))) if np.all(np.isfinite(est[i]))]
    ce = np.array([est[i][:3, 3] for i in ok])
    ct = np.array([truth.video_world_from_cam[i][:3, 3] for i in ok])
    s, R, t = align_similarity(ce, ct, True)
    rot = np.array(
        [
            rotation_error_deg(align_world_from_cam(est[i], s, R, t)[:3, :3], truth.video_world_from_cam[i][:3, :3])
            for i in ok
        ]
    )
    # the rotation that best aligns the orientations themselves: along a video's path (an arc, nearly a line)
    # the centres leave the rotation about it loosely fixed, and the centre fit's error enters every frame
    M = sum(truth.video_world_from_cam[i][:3, :3] @ est[i][:3, :3].T for i in ok)
    U, _, Vt = np.linalg.svd(M)
    Rp = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    rot_p = np.array([rotation_error_deg(Rp @ est[i][:3, :3], truth.video_world_from_cam[i][:3, :3]) for i in ok])
    return {
        "frames": n,
        "posed": len(ok),
        "rotation_deg_median": round(float(np.median(rot)), 4),
        "rotation_deg_p95": round(float(np.percentile(rot, 95)), 4),
        "rotation_deg_max": round(float(rot.max()), 4),
        "centre_fit_rotation_deg": round(rotation_error_deg(R, Rp), 4),
        "orientation_aligned_rotation_deg_median": round(float(np.median(rot_p)), 4),
        "orientation_aligned_rotation_deg_max": round(float(rot_p.max()), 4),
    }


def keyframes(scene: Path, ws: Path) -> dict:
    rec = json.loads((ws / "keyframes.json").read_text())
    blur_path = scene / "truth" / "video_blur.json"
    blurred = set(json.loads(blur_path.read_text())["blurred_frames"]) if blur_path.is_file() else set()
    keys = [k["frame"] for k in rec["keyframes"]]
    judged = set(rec["blurred"])
    return {
        "frames": rec["frames"],
        "keyframes": len(keys),
        "truly_blurred": len(blurred),
        "truly_blurred_chosen": sorted(blurred & set(keys)),
        "judged_blurred": len(judged),
        "truly_blurred_judged": len(blurred & judged),
        "judged_but_sharp": sorted(judged - blurred),
    }


def at_keyframe(scene: Path, ws: Path, at: str) -> str:
    from occlusar.synth import read_truth

    truth = read_truth(scene)
    cast = _caster(truth.scene_ply)
    photo, uv = at.split(":")
    u, v = (float(x) for x in uv.split(","))
    wfc = truth.photos_world_from_cam[photo]
    d = wfc[:3, :3] @ (np.linalg.inv(truth.K_photos) @ [u, v, 1.0])
    X = wfc[:3, 3] + cast(wfc[:3, 3], d / np.linalg.norm(d)) * d / np.linalg.norm(d)
    rec = json.loads((ws / "keyframes.json").read_text())
    registered = _registered(ws)
    w, h = truth.video_size
    best = None
    for kf in rec["keyframes"]:
        if kf["name"] not in registered:
            continue
        T = truth.video_world_from_cam[kf["frame"]]
        cfw = np.linalg.inv(T)
        x = truth.K_video @ (cfw[:3, :3] @ X + cfw[:3, 3])
        if x[2] <= 0:
            continue
        p = x[:2] / x[2]
        ray = X - T[:3, 3]
        seen = abs(cast(T[:3, 3], ray / np.linalg.norm(ray)) - np.linalg.norm(ray)) < 0.01  # not hidden
        off = np.hypot(p[0] - w / 2, p[1] - h / 2)
        if seen and 0 <= p[0] < w and 0 <= p[1] < h and (best is None or off < best[0]):
            best = (off, kf["name"], p)
    if best is None:
        raise SystemExit(f"no registered keyframe sees the point of {at}")
    return f"{best[1]}:{best[2][0]:.1f},{best[2][1]:.1f}"


def _caster(ply: Path):
    """f(origin (3,), unit direction (3,)) -> distance to the true mesh (inf: no hit)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.io.read_triangle_mesh(str(ply)))

    def cast(o, d):
        rays = o3d.core.Tensor(np.r_[o, d][None].astype(np.float32))
        return float(scene.cast_rays(rays)["t_hit"].numpy()[0])

    return cast


def _registered(ws: Path) -> set[str]:
    from occlusar.sfm.colmap_adapter import read_model

    return {im.name for im in read_model(ws / "sparse").images.values()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    p = sub.add_parser("poses")
    p.add_argument("scene", type=Path)
    p.add_argument("poses", type=Path)
    k = sub.add_parser("keyframes")
    k.add_argument("scene", type=Path)
    k.add_argument("workspace", type=Path)
    a = sub.add_parser("at")
    a.add_argument("scene", type=Path)
    a.add_argument("workspace", type=Path)
    a.add_argument("at")
    args = ap.parse_args(argv)
    if args.what == "poses":
        print(json.dumps(poses(args.scene, args.poses)))
    elif args.what == "keyframes":
        print(json.dumps(keyframes(args.scene, args.workspace)))
    else:
        print(at_keyframe(args.scene, args.workspace, args.at))
    return 0


if __name__ == "__main__":
    sys.exit(main())
