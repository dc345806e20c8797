"""Options and result of the composite (video and RGB-D input alike): everything `run_composite` reads."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..camera import Camera
from ..render.composite import DepthBias
from ..render.virtual import Placement
from ..track.tracker import TrackerConfig
from .placement import PlacementRequest

DEFAULT_DEPTH_BIAS = DepthBias.rel
DEFAULT_OCCLUDER_FACES = 60_000
DEFAULT_FPS = 30.0


@dataclass
class CompositeConfig:
    """Options of `occlusar composite`."""

    video: Path
    """Input video file, folder of frames, or RGB-D folder."""
    virtual: list[Path]
    """OBJ files (MTL and textures beside them); coordinates are reconstruction coordinates."""
    output: Path
    """Output video (.mp4, ...) or, for any other name, a folder of PNG frames."""
    workspace: Path | None = None
    """The workspace (scene mesh, tracking map); None: the one workspace under ./occlusar_ws/, or, with
    `mesh` and no workspace there, the mesh alone (see `composite.inputs.resolve_target`)."""
    map_dir: Path | None = None
    """With `mesh` and no workspace: the folder of the tracking map rendered from the mesh (default
    MESH_occlusar_map/ beside it); it holds the composite's record too."""
    placements: list[Placement] = field(default_factory=list)
    """One placement per OBJ (composed on top of its own coordinates); empty = none."""
    placement_requests: list[PlacementRequest] = field(default_factory=list)
    """One --at/--yaw/--obj-up/--obj-units/--anchor request per OBJ, resolved against the workspace on top
    of `placements` (`composite.placement.resolve_placements`); empty = none."""
    masks_dir: Path | None = None
    """Write DIR/000000.png...: 8-bit, 255 where a virtual pixel is visible after occlusion."""
    poses_out: Path | None = None
    """Write the per-frame world_from_cam used (TUM format, nan = no pose)."""
    compare: Path | None = None
    """Write a side-by-side video: without occlusion handling | with it."""
    states: Path | None = None
    """Write the tracker's state per frame (CSV frame,state,inliers,rms_px; `track.states`); tracker only."""
    preview: Path | None = None
    """Write one PNG of the placed objects over the --at photo (or the first frame) instead of the video
    (`composite.preview.run_preview`)."""
    poses_in: Path | None = None
    """Use these poses (TUM world_from_cam, one line per frame, nan = lost) instead of tracking; for an
    RGB-D folder, matched to the frames by timestamp instead of the fused trajectory."""
    intrinsics: Camera | None = None
    """Video camera (`camera.parse_intrinsics` of --intrinsics), scaled to the frames when its size is known;
    default: the reconstruction's camera scaled to the frame size."""
    estimate_focal: bool = False
    """Fit the video's focal length on its first frames before tracking (another camera or zoom)."""
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    """Options of the model tracker (lifting, tracks, thresholds), used when no `poses_in` is given."""
    mesh: Path | None = None
    """Scene mesh to use as the occluder instead of the workspace's mesh/scene.ply."""
    occlusion: bool = True
    """False draws the virtual objects over everything (the no-occlusion baseline)."""
    depth_bias_rel: float = DEFAULT_DEPTH_BIAS
    """Relative depth bias: virtual wins where Z_v < Z_real * (1 + rel) + abs (see render.composite)."""
    depth_bias_abs: float = 0.0
    """Absolute depth bias in world units (needs the depth-test pass)."""
    occlusion_pass: str = "depth-mask"
    """depth-mask: the scene drawn with the objects as a depth mask in one pass, GPU depth test per
    multisample (anti-aliased occlusion edges, coverage masks); depth-test: scene depth rendered in a
    second pass and compared per pixel (slower; edges follow one depth sample per pixel; needed for an
    absolute depth bias)."""
    fps: float | None = None
    """Frame rate of a folder of frames (default 30) or of an RGB-D folder's output (default: from its
    timestamps); a video file keeps its own."""
    occluder_faces: int = DEFAULT_OCCLUDER_FACES
    """The scene mesh is decimated (quadric) to at most this many triangles before it is drawn as the depth
    mask (0 = as it is): depth-only drawing needs only its silhouettes (figures in the README)."""
    edge_refine: bool = True
    """Snap occlusion edges (the scene mesh's silhouettes over the objects) to the frame's colour edges
    (`render.edge_refine`; depth-mask pass only)."""
    moving: str = "auto"
    """Things the photos never saw (a person, a door) hide the objects where they are nearer
    (`composite.moving`): auto (when the scene mesh has an appearance to compare the frames with; else a
    warning and off), on (a mesh without appearance is an error), off."""
    moving_masks: Path | None = None
    """Write DIR/000000.png...: the matte (8-bit) of the moving things found near the objects, per frame."""
    light: str = "auto"
    """The objects' light: auto (the workspace's light.json from the light stage, else the headlight),
    headlight (fixed, from the camera), or a light.json file (`light.model`)."""
    light_dir: str | None = None
    """"x,y,z": the key light's direction (towards the light, world frame), replacing the estimate's."""
    shadows: bool = True
    """Draw the objects' shadows on the real scene: the key light's, and a contact shadow (`composite.shadows`)."""
    encoder_preset: str = "superfast"
    """libx264 preset of the output videos (CRF 18): faster presets write larger files."""
    overwrite: bool = False
    """Replace existing outputs, when they hold only the kind of files this command writes."""
    force: bool = False
    """Redo even if the same composite (same options and inputs) was already made."""


@dataclass(frozen=True)
class CompositeResult:
    """Paths written and per-run statistics (frames, frames with a pose, timings)."""

    output: Path
    masks_dir: Path | None
    poses_out: Path | None
    compare: Path | None
    stats: dict
    skipped: bool = False
    states: Path | None = None
