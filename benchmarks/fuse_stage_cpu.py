"""Where `fuse`'s CPU time goes: each stage run one after the other in one process, CPU ms a frame.

    nice .venv/bin/python benchmarks/fuse_stage_cpu.py [RGBD_DIR]

RGBD_DIR defaults to ../shared/datasets/tum_fr1_rpy. Imports, then per frame PNG decode, tracking depth
(bilateral filter), ICP pyramid, and the tracker's step split into raycast / ICP / integration, all timed
with time.process_time (CPU of every thread of the process, so the 2-thread kernels count in full and no
decode thread overlaps them; the integration runs in line, not behind the next frame's ICP as `fuse` runs
it, so that each part has its own CPU time); then mesh extraction and the PLY / OBJ writes. CPU time is far less
sensitive to the machine's load than wall time; run it on the trees to compare (PYTHONPATH=TREE/src).
"""

from __future__ import annotations

import time

t0 = time.process_time()
import sys  # noqa: E402
import tempfile  # noqa: E402
import types  # noqa: E402
from pathlib import Path  # noqa: E402

import occlusar.rgbd.fuse as fuse  # noqa: E402
from occlusar.rgbd.icp import pyramid  # noqa: E402
from occlusar.rgbd.mesh_io import write_obj, write_ply  # noqa: E402

t_import = time.process_time() - t0
DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "tum_fr1_rpy"


def main() -> None:
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT
    fuse.time = types.SimpleNamespace(perf_counter=time.process_time)  # the tracker's stage timers in CPU time
    cfg = fuse.FuseConfig(rgbd=root, integrate_behind=False)
    seq = fuse.open_sequence(cfg)
    tracker = fuse.Tracker(seq, cfg)
    cpu = {"decode": 0.0, "bilateral": 0.0, "pyramid": 0.0}
    for frame in seq.frames:
        a = time.process_time()
        rgb, depth = seq.read(frame)
        b = time.process_time()
        td = fuse.tracking_depth(depth, cfg.bilateral)
        c = time.process_time()
        icp = tracker.cfg.icp  # the steps fuse takes at this frame size (older trees have no coarsest_step)
        steps = (icp.fine_step, icp.coarse_step) + ((icp.coarsest_step,) if hasattr(icp, "coarsest_step") else ())
        src = pyramid(td, seq.K_opencv, len(icp.iterations), *steps)
        d = time.process_time()
        tracker.step(rgb, depth, src)
        cpu["decode"] += b - a
        cpu["bilateral"] += c - b
        cpu["pyramid"] += d - c
    tracker.finish()
    n = len(seq.frames)
    cpu.update(
        raycast=tracker.timing["raycast_s"], icp=tracker.timing["icp_s"], integrate=tracker.timing["integrate_s"]
    )
    a = time.process_time()
    mesh = tracker.vol.extract_mesh(cfg.mesh_weight_threshold)
    b = time.process_time()
    with tempfile.TemporaryDirectory() as tmp:
        write_ply(Path(tmp) / "m.ply", mesh.vertices, mesh.faces, mesh.rgba)
        c = time.process_time()
        write_obj(Path(tmp) / "m.obj", mesh.vertices, mesh.faces, mesh.rgba[:, :3] / 255.0)
        d = time.process_time()
    print(f"{n} frames {seq.width}x{seq.height}; CPU ms a frame:")
    for k, v in cpu.items():
        print(f"  {k:10s} {1e3 * v / n:7.1f}")
    print(f"imports {t_import:.2f} s, mesh extraction {b - a:.2f} s, PLY {c - b:.2f} s, OBJ {d - c:.2f} s")
    print(f"whole process {time.process_time():.1f} CPU s, {len(mesh.faces)} faces")


if __name__ == "__main__":
    main()
