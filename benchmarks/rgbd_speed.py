"""Speed of `fuse` (frame-to-model ICP + TSDF) at 640x480 and at the study's 170x128, and our numba ICP vs
Open3D's point-to-plane RGB-D odometry on the same frame pairs.

    nice .venv/bin/python benchmarks/rgbd_speed.py [RGBD_DIR] [--frames 60]

RGBD_DIR defaults to ../shared/datasets/tum_fr1_rpy. Prints fps and per-frame ms (raycast of the model,
ICP, TSDF integration, time waiting for PNG decode; since the ICP pyramid is built in the decode thread,
overlapped, its own time is pyramid_ms and ICP excludes it) per resolution, then for 30 consecutive
frame pairs the time and the error against groundtruth.txt of the relative motion for both ICPs. Timings
on a shared machine are noisy: compare the figures of one run.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from occlusar.geometry import invert, rotation_error_deg
from occlusar.poses_io import read_tum
from occlusar.rgbd.fuse import FuseConfig, open_sequence, track_and_fuse
from occlusar.rgbd.icp import ICPConfig, icp, normal_map, pyramid, vertex_map
from occlusar.timestamps import nearest_in_time

DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "tum_fr1_rpy"


def resized_copy(seq, out: Path, width: int, height: int, n: int) -> Path:
    """A TUM-layout copy of the first n frames at width x height (nearest-neighbour depth), K scaled."""
    (out / "rgb").mkdir(parents=True)
    (out / "depth").mkdir()
    rgb_lines, depth_lines = [], []
    for f in seq.frames[:n]:
        rgb, depth = seq.read(f)
        cv2.imwrite(
            str(out / "rgb" / f.rgb_path.name),
            cv2.resize(rgb[:, :, ::-1], (width, height), interpolation=cv2.INTER_AREA),
        )
        d16 = np.round(depth * 5000).astype(np.uint16)
        cv2.imwrite(
            str(out / "depth" / f.depth_path.name), cv2.resize(d16, (width, height), interpolation=cv2.INTER_NEAREST)
        )
        rgb_lines.append(f"{f.timestamp:.6f} rgb/{f.rgb_path.name}")
        depth_lines.append(f"{f.timestamp:.6f} depth/{f.depth_path.name}")
    (out / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (out / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    (out / "intrinsics.json").write_text(json.dumps(seq.camera.scaled_to(width, height).to_json()))
    return out


def fuse_speed(rgbd: Path, n: int, **kw) -> dict:
    cfg = FuseConfig(rgbd=rgbd, max_frames=n, **kw)
    seq = open_sequence(cfg)
    track_and_fuse(seq, FuseConfig(rgbd=rgbd, max_frames=3))  # numba compile / warm-up
    _, _, _, stats = track_and_fuse(seq, cfg)
    return {
        k: stats[k]
        for k in (
            "width",
            "height",
            "frames",
            "tracked",
            "fps",
            "raycast_ms",
            "icp_ms",
            "integrate_ms",
            "pyramid_ms",
            "read_wait_ms",
        )
        if k in stats
    }


def icp_comparison(seq, gt_path: Path, pairs: int = 30) -> dict:
    """Frame-to-frame relative motion i -> i+1 by our ICP and by Open3D's multi-scale point-to-plane odometry."""
    import open3d as o3d
    import open3d.core as o3c

    tg, Pg = read_tum(gt_path)

    def gt(t):
        return Pg[nearest_in_time([t], tg, np.inf)[0]]

    K = seq.K_opencv
    intr = o3c.Tensor(K)
    crit = [o3d.t.pipelines.odometry.OdometryConvergenceCriteria(i) for i in (8, 5, 0)]  # coarse .. fine? see below
    # Open3D lists criteria fine to coarse (iterations per level, finest first): mirror ours (0, 5, 8)
    crit = [o3d.t.pipelines.odometry.OdometryConvergenceCriteria(i) for i in (1, 5, 8)]
    out = {"ours": {"ms": [], "t_err_mm": [], "r_err_deg": []}, "open3d": {"ms": [], "t_err_mm": [], "r_err_deg": []}}
    frames = seq.frames[: pairs + 1]
    data = [seq.read(f) for f in frames]
    for i in range(pairs):
        (rgb_a, da), (rgb_b, db) = data[i], data[i + 1]
        true = invert(gt(frames[i].timestamp)) @ gt(frames[i + 1].timestamp)  # a_from_b
        t0 = time.perf_counter()
        Vt = vertex_map(da, K)
        res = icp(pyramid(db, K, 3), Vt, normal_map(Vt), K, np.eye(4), ICPConfig(iterations=(1, 5, 8)))
        t1 = time.perf_counter()
        src = o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(o3c.Tensor(rgb_b)), o3d.t.geometry.Image(o3c.Tensor(db)))
        dst = o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(o3c.Tensor(rgb_a)), o3d.t.geometry.Image(o3c.Tensor(da)))
        t2 = time.perf_counter()
        r = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale(
            src, dst, intr, o3c.Tensor(np.eye(4)), 1.0, 3.0, crit, o3d.t.pipelines.odometry.Method.PointToPlane
        )
        t3 = time.perf_counter()
        T_o3d = r.transformation.numpy()  # target_from_source = a_from_b
        for name, T, ms in (("ours", res.ref_from_cam, t1 - t0), ("open3d", T_o3d, t3 - t2)):
            out[name]["ms"].append(1e3 * ms)
            out[name]["t_err_mm"].append(1e3 * np.linalg.norm(T[:3, 3] - true[:3, 3]))
            out[name]["r_err_deg"].append(rotation_error_deg(T[:3, :3], true[:3, :3]))
    return {k: {m: round(float(np.median(v)), 3) for m, v in d.items()} for k, d in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("rgbd", nargs="?", type=Path, default=DEFAULT)
    ap.add_argument("--frames", type=int, default=60)
    a = ap.parse_args()
    seq = open_sequence(FuseConfig(rgbd=a.rgbd))
    rows = {
        f"{seq.width}x{seq.height}": fuse_speed(a.rgbd, a.frames),
        f"{seq.width}x{seq.height}, model every 2nd frame": fuse_speed(a.rgbd, a.frames, model_every=2),
    }
    with tempfile.TemporaryDirectory() as tmp:
        small = resized_copy(seq, Path(tmp) / "small", 170, 128, a.frames)
        rows["170x128"] = fuse_speed(small, a.frames)
        rows["170x128, 2 cm voxels"] = fuse_speed(small, a.frames, voxel_size=0.02)
    for k, v in rows.items():
        print(f"fuse {k}: {json.dumps(v)}")
    gt = a.rgbd / "groundtruth.txt"
    if gt.exists():
        print("frame-to-frame ICP, median over 30 pairs:", json.dumps(icp_comparison(seq, gt)))


if __name__ == "__main__":
    main()
