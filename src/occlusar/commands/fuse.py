"""`occlusar fuse`: an RGB-D sequence -> camera trajectory (frame-to-model ICP) and TSDF scene mesh."""

from __future__ import annotations

from pathlib import Path

import click

from ..camera import OPENCV, intrinsics_help
from ..console import summary
from ..rgbd.config import FuseConfig  # not rgbd.fuse: its compiled kernels are imported later


@click.command("fuse")
@click.argument("rgbd", type=click.Path(path_type=Path))
@click.option(
    "-w",
    "--workspace",
    type=click.Path(path_type=Path),
    required=True,
    help="Workspace folder (trajectory.txt, mesh/scene.ply, mesh/scene.obj are written there).",
)
@click.option(
    "--layout",
    type=click.Choice(["auto", "tum", "redwood"]),
    default="auto",
    show_default=True,
    help="TUM (rgb.txt, depth.txt, depth/5000) or Redwood/Open3D (color/, depth/, depth/1000).",
)
@click.option(
    "--intrinsics",
    help=intrinsics_help(
        OPENCV,
        "intrinsics.json in RGBD, else TUM fr1 517.3,516.5,318.6,"
        "255.3 or Redwood 525,525,319.5,239.5 (scaled from 640x480).",
    ),
)
@click.option("--depth-scale", type=float, help="Depth units per metre (default 5000 TUM, 1000 Redwood).")
@click.option(
    "--max-depth", type=float, default=FuseConfig.max_depth, show_default=True, help="Ignore depth beyond this (m)."
)
@click.option("--voxel-size", type=float, default=FuseConfig.voxel_size, show_default=True, help="TSDF voxel size (m).")
@click.option(
    "--mesh-min-weight",
    type=float,
    default=FuseConfig.mesh_weight_threshold,
    show_default=True,
    help="Mesh only surfaces seen in at least this many frames.",
)
@click.option("--max-frames", type=int, default=FuseConfig.max_frames, help="Use only the first N frames (0 = all).")
@click.option("--stride", type=int, default=FuseConfig.stride, show_default=True, help="Use every N-th frame.")
@click.option(
    "--frame-timeout",
    type=click.FloatRange(min=0),
    default=FuseConfig.timeout_s,
    show_default=True,
    help="Seconds one frame (or the mesh extraction) may take before fuse stops with an error naming "
    "it (0 = no limit).",
)
@click.option("--force", is_flag=True, help="Redo even if already fused, or rebuild a workspace of other input.")
def command(
    rgbd,
    workspace,
    layout,
    intrinsics,
    depth_scale,
    max_depth,
    voxel_size,
    mesh_min_weight,
    max_frames,
    stride,
    frame_timeout,
    force,
):
    """Track an RGB-D sequence by point-to-plane ICP against the fused model and fuse it into a TSDF mesh."""
    from ..camera import parse_intrinsics
    from ..errors import InputError
    from ..rgbd.config import open_sequence, selected_frames
    from ..rgbd.early import EarlyDecode
    from ..workspace import Workspace

    if voxel_size <= 0 or stride < 1 or max_frames < 0:
        raise InputError("--voxel-size must be positive, --stride at least 1, --max-frames not negative")
    camera = parse_intrinsics(intrinsics, OPENCV) if intrinsics else None
    cfg = FuseConfig(
        rgbd=rgbd,
        layout=layout,
        intrinsics=camera,
        depth_scale=depth_scale,
        max_depth=max_depth,
        voxel_size=voxel_size,
        mesh_weight_threshold=mesh_min_weight,
        max_frames=max_frames,
        stride=stride,
        timeout_s=frame_timeout,
    )
    ws = Workspace(workspace)
    with ws.write_lock("fuse"):
        seq = open_sequence(cfg)
        # the first frames decode on a thread of their own while the tracker's kernels import
        early = EarlyDecode(seq, selected_frames(seq, cfg))
        from ..rgbd.blas_preload import preload_cython_blas

        preload_cython_blas()  # numba's BLAS check without importing scipy.linalg: about 0.3 s of the start
        from ..rgbd.fuse import run_fuse

        res = run_fuse(ws, cfg, force=force, early=early)
    s = res.stats
    rows = [
        ("frames", f"{s['tracked']} tracked of {s['frames']} ({s['lost']} lost, {s['skipped']} unusable)"),
        ("image size", f"{s['width']}x{s['height']}"),
        ("speed", f"{s['fps']} fps ({s['wall_s']} s)"),
        (
            "per frame (ms)",
            f"raycast {s['raycast_ms']}, ICP {s['icp_ms']}, integrate {s['integrate_ms']}, "
            f"waiting for decode {s['read_wait_ms']}",
        ),
        ("mesh", f"{s['mesh_vertices']} vertices, {s['mesh_faces']} faces"),
        ("trajectory", res.trajectory),
        ("scene mesh", f"{res.scene_ply} (+ .obj)"),
    ]
    if res.skipped:
        rows.insert(0, ("status", "up to date (skipped; --force to redo)"))
    summary("fuse", rows)
