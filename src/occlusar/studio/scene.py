"""What the studio shows, read from a workspace: the scene mesh (for picking and, lighter, for the browser),
the reconstructed photos with thumbnails, the floor grid's step and the tracked path of a video.

All in the scene frame (z up, the floor at z = 0 when the frame is upright), the frame composite places in.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import Camera, camera_from_colmap
from ..composite.occluder import decimate_occluder, load_scene_mesh
from ..errors import InputError
from ..geometry import invert
from ..poses_io import read_tum
from ..sfm.align import read_scene_frame
from ..sfm.colmap_adapter import read_model
from ..workspace import Workspace

log = logging.getLogger(__name__)

BROWSER_FACES = 300_000
"""Most triangles sent to the browser: software WebGL draws a 300k-face textured mesh in well under a second."""
THUMB_PX = 240


@dataclass(frozen=True)
class Photo:
    """A reconstructed photo: camera (COLMAP pixel convention, working-copy size), world_from_cam (4, 4) in
    the scene frame, and a thumbnail (h, w, 3) uint8 (None when the working copy is unreadable)."""

    name: str
    camera: Camera
    world_from_cam: np.ndarray
    thumbnail: np.ndarray | None

    @property
    def fov_y(self) -> float:
        """Vertical field of view, radians."""
        return 2.0 * math.atan(self.camera.height / (2.0 * self.camera.K_colmap[1, 1]))

    @property
    def aspect(self) -> float:
        return self.camera.width / self.camera.height


def has_workspace(root: Path) -> bool:
    return (Path(root) / "manifest.json").is_file()


def pick_mesh(ws: Workspace):
    """The scene mesh objects are placed on (trimesh.Trimesh, mesh/scene.ply): the one `composite --at` ray
    casts. InputError (one line) when the workspace has none."""

    mesh, _ = load_scene_mesh(ws, None)
    return mesh


def browser_mesh(ws: Workspace, pick, max_faces: int = BROWSER_FACES):
    """The mesh drawn in the page: the textured OBJ when there is one small enough, else `pick` (scene.ply)
    decimated to `max_faces` with its vertex colours (grey without). Returns (trimesh.Trimesh, description)."""
    import trimesh

    tex = ws.scene_textured_obj
    if tex.is_file():
        try:
            m = trimesh.load(str(tex), force="mesh", process=False)
            if isinstance(m, trimesh.Trimesh) and 0 < len(m.faces) <= max_faces:
                return m, f"textured mesh {tex.name}, {len(m.faces)} faces"
            log.info(
                "textured mesh %s has %d faces (> %d): showing the decimated scene mesh",
                tex.name,
                len(m.faces),
                max_faces,
            )
        except Exception as e:  # noqa: BLE001 - a broken texture must not stop the studio
            log.warning("cannot load %s (%s: %s): showing the untextured mesh", tex, type(e).__name__, e)
    if len(pick.faces) <= max_faces:
        return pick, f"scene mesh {ws.scene_ply.name}, {len(pick.faces)} faces"

    small = decimate_occluder(pick, max_faces)
    colors = getattr(pick.visual, "vertex_colors", None)
    if colors is not None and len(colors) == len(pick.vertices):  # nearest original vertex's colour
        from scipy.spatial import cKDTree

        idx = cKDTree(np.asarray(pick.vertices)).query(np.asarray(small.vertices))[1]
        small.visual.vertex_colors = np.asarray(colors)[idx]
    return small, f"scene mesh {ws.scene_ply.name} decimated to {len(small.faces)} faces for the browser"


def read_photos(ws: Workspace, thumb_px: int = THUMB_PX) -> list[Photo]:
    """The photos of the scene-frame model, sorted by name (empty when the workspace has no model)."""
    import cv2

    try:
        model_dir = ws.scene_model_dir
    except InputError:
        return []
    if not model_dir.is_dir():
        return []
    model = read_model(model_dir)
    out = []
    for im in sorted(model.images.values(), key=lambda i: i.name):
        cam = model.cameras[im.camera_id]
        try:
            camera = camera_from_colmap(cam.model, cam.params, cam.width, cam.height)
        except InputError:
            continue  # a fisheye camera: not shown
        bgr = cv2.imread(str(ws.images_dir / im.name), cv2.IMREAD_COLOR)
        thumb = None
        if bgr is not None:
            s = thumb_px / max(bgr.shape[:2])
            thumb = cv2.resize(bgr, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)[..., ::-1].copy()
        out.append(Photo(im.name, camera, invert(np.asarray(im.cam_from_world, np.float64)), thumb))
    return out


def scene_units(ws: Workspace) -> str:
    """'metres' or 'reconstruction units' (or another unit the alignment stage recorded)."""

    try:
        frame = read_scene_frame(ws)
    except (OSError, ValueError, KeyError):
        return "reconstruction units"
    units = frame.stats.get("units")
    if units:
        return str(units)
    return "metres" if frame.source in ("align-to",) else "reconstruction units"


def grid_step(extent: float) -> float:
    """A round cell size (1, 2 or 5 times a power of ten) giving about 20 cells across `extent`."""
    raw = max(float(extent), 1e-9) / 20.0
    p = 10.0 ** math.floor(math.log10(raw))
    return next(m * p for m in (1.0, 2.0, 5.0, 10.0) if m * p >= raw)


def video_poses(ws: Workspace, video: Path | None) -> list[np.ndarray] | None:
    """world_from_cam (4, 4) per frame of the video's last composite run in this workspace (its --poses TUM
    file, the record's output `poses_out`; nan where the frame was lost), or None when there is none."""

    rec = ws.stage("composite")
    if rec is None or video is None:
        return None
    poses = rec.outputs.get("poses_out") if isinstance(rec.outputs, dict) else None
    if not poses:
        return None
    cfg_video = str(rec.config.get("video", ""))
    if cfg_video and Path(cfg_video).resolve() != Path(video).resolve():
        return None
    try:
        _, world_from_cam = read_tum(ws.path(poses) if not Path(poses).is_absolute() else Path(poses))
    except (OSError, ValueError, InputError):
        return None
    return [np.asarray(T, np.float64) for T in world_from_cam]


def tracked_path(ws: Workspace, video: Path | None) -> np.ndarray | None:
    """Camera centres (N, 3) of the posed frames of `video_poses`, or None with fewer than two."""
    poses = video_poses(ws, video)
    if poses is None:
        return None
    c = np.asarray([T[:3, 3] for T in poses if np.all(np.isfinite(T))])
    return c if len(c) >= 2 else None


def manifest_summary(ws: Workspace) -> dict:
    """Stage name -> status, for the page's header."""
    try:
        return {k: v.get("status") for k, v in json.loads(ws.manifest_path.read_text()).get("stages", {}).items()}
    except (OSError, ValueError, AttributeError):
        return {}
