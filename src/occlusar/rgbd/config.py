"""The settings of `occlusar fuse` (`FuseConfig`, `ICPConfig`) and the frames they select.

Kept apart from the tracker so that the command reads its defaults, opens the sequence and starts decoding
frames (`rgbd.early`) before the compiled kernels are imported (numba alone is about a second of the start).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..camera import Camera
from .io import RGBDFrame, RGBDSequence, open_rgbd


@dataclass(frozen=True)
class ICPConfig:
    """Point-to-plane ICP settings."""

    iterations: tuple[int, ...] = (3, 5, 8)
    """Gauss-Newton iterations per pyramid level, fine to coarse (the length is the number of levels).
    Iterating at the finest level matters on clean-geometry scenes, not on noisy sensor depth
    (docs/design-notes.md)."""
    dist_threshold: float = 0.10
    """Correspondences further apart than this (metres) are rejected at the finest level (x2 per coarser level)."""
    angle_threshold_deg: float = 30.0
    """Correspondences whose normals differ by more than this are rejected."""
    huber: float = 0.02
    """Huber threshold of the point-to-plane residual (metres)."""
    fine_step: int = 3
    """Use every n-th pixel of every n-th row at the finest level (its iterations and the quality check).
    The model map is 0.4 of the frame's size, so 3 still gives about 0.7 source pixels per model pixel: 2 was
    half the ICP time of 1 at the same accuracy, 3 a further third of the finest level's (docs/rgbd.md). `fuse`
    takes no larger step than frame width / map width, rounded up (2 at 320x240, 1 at 160x120)."""
    coarse_step: int = 2
    """Use every n-th pixel of every n-th row at the middle level (level 1); the coarser ones: `coarsest_step`.
    The finest level refines what it finds: a quarter of its cost, the same accuracy (docs/design-notes.md)."""
    coarsest_step: int = 2
    """Use every n-th pixel of every n-th row at the levels below the middle one: the coarsest level's 8
    iterations over every pixel of its 160x120 were a third of the ICP's work (docs/rgbd.md)."""
    stop_rotation_deg: float = 0.01
    """A level stops when the update rotates less than this ..."""
    stop_translation: float = 1e-4
    """... and translates less than this (metres)."""
    stop_growth: float = 1.0
    """Both stop thresholds are multiplied by this at each coarser level (level l: stop_growth ** l): a coarse
    level need not converge further than what the next finer level corrects anyway."""
    min_inlier_fraction: float = 0.15
    """Tracking fails when fewer of the frame's valid pixels find a correspondence at the finest level."""
    max_rms: float = 0.04
    """Tracking fails when the finest level's RMS point-to-plane residual exceeds this (metres). Real Kinect
    frames with motion blur reach 2-2.5 cm (tum_fr1_rpy) while tracked well; a lost frame is far above."""


@dataclass(frozen=True)
class FuseConfig:
    """Options of `occlusar fuse`."""

    rgbd: Path
    """RGB-D folder (TUM: rgb.txt, depth.txt, rgb/, depth/; Redwood: color/, depth/)."""
    layout: str = "auto"
    """tum, redwood or auto."""
    intrinsics: Camera | None = None
    """The sensor's camera (`camera.parse_intrinsics`, OpenCV pixel convention); default: the folder's
    intrinsics.json, else per layout (`rgbd.io.DEFAULT_INTRINSICS`)."""
    depth_scale: float | None = None
    """Depth units per metre; default 5000 (TUM) or 1000 (Redwood)."""
    max_depth: float = 4.0
    """Depth readings beyond this (metres) are ignored."""
    voxel_size: float = 0.01
    """TSDF voxel size (metres)."""
    trunc_voxels: float = 4.0
    """TSDF truncation distance in voxels."""
    mesh_weight_threshold: float = 3.0
    """Mesh only voxels observed by at least this many frames (0 keeps single-view surfaces)."""
    model_scale: float = 0.4
    """Resolution of the raycast model map that frames are tracked against, relative to the frames (the map
    is kept at least 160 px wide): a smaller map raycasts faster and tracks slightly worse
    (docs/design-notes.md)."""
    model_every: int = 1
    """Raycast the model map every N tracked frames (frames between are tracked against the last map,
    at its pose); 1 = every frame, as KinectFusion. 2 loses many frames over whole sequences, cause not
    found (docs/design-notes.md)."""
    model_reuse_rotation_deg: float = 0.0
    """A frame is tracked against the last frame's map again (no raycast) when the last tracked pose turned
    less than this (degrees) ..."""
    model_reuse_translation: float = 0.0
    """... and moved less than this (metres) from the map's pose, at most `model_reuse_max` frames in a row;
    0 and 0 (the default) raycast every `model_every` frames. At 1.25 degrees and 7 mm fr1_rpy reuses 25 of
    149 maps, ATE 1.369 -> 1.362 cm, but only 3.4 % less CPU in the tracking loop (the reused maps are the
    cheap ones to raycast); 2 degrees lost 4 mm of ATE (docs/rgbd.md)."""
    model_reuse_max: int = 1
    """Most frames in a row tracked against a map raycast for an earlier frame under the two limits above."""
    integrate_behind: bool = True
    """Fuse a tracked frame into the volume on a worker thread while the next frame is tracked: that frame's
    model map is raycast at the right pose from the volume without the frame just before it (ICP reads only
    the map, so the two never touch the same memory and the run stays deterministic)."""
    integrate_min_rotation_deg: float = 2.0
    """A tracked frame is fused only when it has turned more than this (degrees) ..."""
    integrate_min_translation: float = 0.008
    """... or moved more than this (metres) since the last frame fused, or when `integrate_max_skip` frames
    in a row were left out; 0 and 0 fuse every frame (KinectFusion). A frame left out is still tracked
    (its pose is written) and guides the next map's rays; its depth adds nothing the volume lacks."""
    integrate_max_skip: int = 1
    """Most tracked frames in a row left out of the volume by the two limits above."""
    constant_velocity: bool = False
    """Always also try ICP from the previous pose times the last frame-to-frame motion (else only when the
    previous-pose start fails or ends with a residual above half of `icp.max_rms`), keep the better."""
    icp: ICPConfig = field(default_factory=ICPConfig)
    """Point-to-plane ICP settings."""
    bilateral: bool = True
    """Bilateral-filter the depth used for tracking (the raw depth is fused)."""
    max_frames: int = 0
    """Use only the first N frames (0 = all)."""
    stride: int = 1
    """Use every N-th frame."""
    timeout_s: float = 120.0
    """Seconds one frame (tracking and fusion) or the final mesh extraction may take; past it the stage stops
    with an error naming the frame, rather than waiting forever on a library call that hangs (0 = no limit)."""


def open_sequence(cfg: FuseConfig) -> RGBDSequence:
    """The RGB-D sequence named by the config."""
    return open_rgbd(cfg.rgbd, cfg.layout, cfg.intrinsics, cfg.depth_scale, cfg.max_depth)


def selected_frames(seq: RGBDSequence, cfg: FuseConfig) -> list[RGBDFrame]:
    """The frames fuse tracks: every `stride`-th, the first `max_frames` of them (0 = all)."""
    frames = seq.frames[:: max(1, cfg.stride)]
    return frames[: cfg.max_frames] if cfg.max_frames else frames
