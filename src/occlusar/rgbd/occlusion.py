"""One RGB-D frame composited against its SENSOR depth: virtual objects drawn where they are nearer.

Z_real is the frame's own depth reading; where the sensor has a hole (0) it is filled from the fused mesh
(or --mesh) rendered at that pose, or from the nearest reading 2 px away when that is nearer (see
`real_depth_with_holes_filled`). The per-pixel test and blending are `occlusar.render.composite`'s
(`composite_frame`, `DepthBias`), the virtual layer comes from its `OcclusionRenderer`, drawn with the
sequence's camera in COLMAP's pixel convention. The run around it is `occlusar.composite.rgbd`.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from ..geometry import invert
from ..render.composite import DepthBias, OcclusionRenderer, composite_frame
from ..timestamps import nearest_in_time
from .io import FrameError, RGBDSequence

log = logging.getLogger(__name__)


def poses_for_frames(
    seq: RGBDSequence, times: np.ndarray, world_from_cam: np.ndarray, max_dt: float = 0.02
) -> list[np.ndarray | None]:
    """Per frame: the trajectory's world_from_cam at the nearest timestamp (within max_dt), else None."""
    idx = nearest_in_time([f.timestamp for f in seq.frames], times, max_dt)
    return [world_from_cam[j] if j >= 0 and np.all(np.isfinite(world_from_cam[j])) else None for j in idx]


def real_depth_with_holes_filled(
    sensor_depth: np.ndarray,
    mesh_depth: np.ndarray | None,
    roi: tuple[int, int, int, int] | None = None,
    edge_px: int = 2,
) -> np.ndarray:
    """Z_real inside `roi`: the sensor depth (H, W) where it has a reading, else a fill.

    Depth sensors lose readings mostly in bands along depth discontinuities (structured-light shadows,
    mixed pixels), i.e. exactly on occlusion boundaries. A hole takes the NEARER of the fused mesh's depth
    there (`mesh_depth`, (h, w) inside roi, 0 = none) and the nearest sensor reading within `edge_px`
    pixels: the mesh alone lets a thin foreground edge lost in the band fall back to the background
    (figures in docs/design-notes.md).
    """
    x0, y0, x1, y1 = roi if roi is not None else (0, 0, sensor_depth.shape[1], sensor_depth.shape[0])
    sensor = sensor_depth[y0:y1, x0:x1]
    holes = sensor <= 0
    if not holes.any():
        return sensor
    # nearest reading within edge_px: erosion (a min filter) with holes as +inf, on a margin around roi
    m = edge_px
    ya, yb, xa, xb = (
        max(y0 - m, 0),
        min(y1 + m, sensor_depth.shape[0]),
        max(x0 - m, 0),
        min(x1 + m, sensor_depth.shape[1]),
    )
    big = np.where(sensor_depth[ya:yb, xa:xb] > 0, sensor_depth[ya:yb, xa:xb], np.float32(np.inf)).astype(np.float32)
    near = cv2.erode(big, np.ones((2 * m + 1, 2 * m + 1), np.uint8))[
        y0 - ya : y0 - ya + (y1 - y0), x0 - xa : x0 - xa + (x1 - x0)
    ]
    near[~np.isfinite(near)] = 0
    fill = near
    if mesh_depth is not None:
        both = (mesh_depth > 0) & (near > 0)
        fill = np.where(both, np.minimum(mesh_depth, near), np.maximum(mesh_depth, near))
    return np.where(holes, fill, sensor).astype(np.float32)


def composite_rgbd_frame(
    seq,
    frame,
    world_from_cam,
    occ: OcclusionRenderer,
    bias: DepthBias,
    stats: dict,
    occlusion: bool = True,
    want_plain: bool = False,
):
    """(frame with the objects, mask (H, W) uint8, the frame drawn without occlusion or None)."""
    try:
        rgb, depth = seq.read(frame)
    except FrameError as e:
        log.warning("frame %s passed through without objects: %s", frame.name, e)
        stats["unusable_frames"] += 1
        rgb = cv2.imread(str(frame.rgb_path), cv2.IMREAD_COLOR)
        rgb = np.zeros((seq.height, seq.width, 3), np.uint8) if rgb is None else rgb[:, :, ::-1]
        return rgb, np.zeros(rgb.shape[:2], np.uint8), rgb
    empty = np.zeros(rgb.shape[:2], np.uint8)
    if world_from_cam is None:
        return rgb, empty, rgb
    stats["frames_with_pose"] += 1
    layers = occ.render(invert(world_from_cam), occlusion=occlusion)
    if layers is None:
        return rgb, empty, rgb
    stats["frames_with_objects_in_view"] += 1
    plain = None
    if want_plain:
        plain = composite_frame(rgb, layers.rgb, layers.depth, None, bias, layers.alpha, layers.roi)[0]
    if not occlusion:
        out, mask = composite_frame(rgb, layers.rgb, layers.depth, None, bias, layers.alpha, layers.roi)
        return out, mask, plain
    x0, y0, x1, y1 = layers.roi
    stats["hole_pixels_filled"] += int(np.count_nonzero((depth[y0:y1, x0:x1] <= 0) & (layers.depth > 0)))
    real = real_depth_with_holes_filled(depth, layers.real_depth, layers.roi)
    out, mask = composite_frame(rgb, layers.rgb, layers.depth, real, bias, layers.alpha, layers.roi)
    return out, mask, plain
