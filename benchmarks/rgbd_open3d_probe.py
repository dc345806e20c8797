"""Which Open3D 0.20 VoxelBlockGrid calls hang? Repeat each on a real-size sequence in child processes.

    nice .venv/bin/python benchmarks/rgbd_open3d_probe.py SCENE [--procs 6] [--reps 10] [--timeout 60]

SCENE is a synthetic scene folder with rgbd/ and truth/ (e.g. benchmarks/fuse_repeat.py's room sequence).
Each child process repeats `--reps` times, on a fresh volume (1 cm voxels, 4 voxel truncation, 4 m depth, as
`fuse`), one of:
  raycast    integrate frame 0, then Open3D's ray_cast at the same pose (the call `fuse` used to make)
  integrate  integrate every frame at its true pose (compute_unique_block_coordinates + integrate)
  extract    integrate every frame, then extract_triangle_mesh
and prints a line after each call. A child still running after `--timeout` seconds is killed and counted as
hung, with the number of calls it had finished. Prints one JSON line per mode.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import sys, time
import numpy as np
import open3d as o3d, open3d.core as o3c
from pathlib import Path
from occlusar.geometry import invert
from occlusar.poses_io import read_tum
from occlusar.rgbd.fuse import FuseConfig, open_sequence
o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
scene, mode, reps = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
seq = open_sequence(FuseConfig(rgbd=scene / "rgbd"))
_, world_from_cam = read_tum(scene / "truth" / "video_world_from_cam.txt")
frames = [seq.read(f) for f in seq.frames] if mode != "raycast" else [seq.read(seq.frames[0])]
K = o3c.Tensor(seq.K_opencv if hasattr(seq, "K_opencv") else seq.K)
dev = o3c.Device("CPU:0")
for r in range(reps):
    grid = o3d.t.geometry.VoxelBlockGrid(("tsdf", "weight", "color"), (o3c.float32, o3c.float32, o3c.float32),
                                         ((1), (1), (3)), 0.01, 8, 40000, dev)
    t0 = time.perf_counter()
    for (rgb, depth), w in zip(frames, world_from_cam):
        extr = o3c.Tensor(invert(invert(world_from_cam[0]) @ w))  # cam_from_world, world = first camera
        d = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth, np.float32)))
        c = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(rgb, np.float32) / 255))
        blocks = grid.compute_unique_block_coordinates(d, K, extr, 1.0, 4.0, 4.0)
        grid.integrate(blocks, d, c, K, K, extr, 1.0, 4.0, 4.0)
    if mode == "raycast":
        grid.ray_cast(blocks, K, extr, seq.width // 2, seq.height // 2, render_attributes=["depth"],
                      depth_scale=1.0, depth_min=0.05, depth_max=4.0, weight_threshold=1.0,
                      trunc_voxel_multiplier=4.0, range_map_down_factor=8)
    elif mode == "extract":
        grid.extract_triangle_mesh(weight_threshold=3.0)
    print(f"{mode} {r + 1} {time.perf_counter() - t0:.2f}", flush=True)
"""


def probe(scene: Path, mode: str, procs: int, reps: int, timeout: float) -> dict:
    done, hung = [], 0
    for _ in range(procs):
        try:
            p = subprocess.run(
                [sys.executable, "-c", CHILD, str(scene), mode, str(reps)],
                capture_output=True,
                text=True,
                timeout=timeout,
            )
            out = p.stdout
            if p.returncode:
                raise RuntimeError(p.stderr.strip().splitlines()[-1])
        except subprocess.TimeoutExpired as e:
            hung += 1
            out = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        done.append(sum(1 for line in out.splitlines() if line.startswith(mode)))
    return {
        "mode": mode,
        "processes": procs,
        "calls_per_process": reps,
        "hung_processes": hung,
        "calls_finished": sum(done),
        "calls_finished_per_process": done,
        "timeout_s": timeout,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", type=Path)
    ap.add_argument("--modes", default="raycast,integrate,extract")
    ap.add_argument("--procs", type=int, default=6)
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--timeout", type=float, default=60.0)
    a = ap.parse_args()
    for mode in a.modes.split(","):
        print(json.dumps(probe(a.scene, mode, a.procs, a.reps, a.timeout)), flush=True)


if __name__ == "__main__":
    main()
