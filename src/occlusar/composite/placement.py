"""Placement options resolved against a workspace: --at, --yaw, --obj-up, --obj-units, --anchor.

`--at PHOTO:u,v` ray casts a pixel of a reconstructed photo (its pose and camera from the workspace's
scene-frame model) onto the scene mesh; `--at x,y,z` is a point in scene coordinates; the object's origin
(or, with `--anchor base`, the centre of its bounding box's base) stands there, upright along the scene's
+z, turned by `--yaw`. The geometry is `render.placement`; this module looks up photos and meshes. `export`
places its objects with the same code, so an exported object stands where composite draws it.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import Camera, camera_from_colmap
from ..errors import InputError
from ..render.placement import AtPixel, AtPoint, pixel_in_image, pixel_ray, ray_mesh_hit, refine_hit, scene_from_object
from ..render.virtual import Placement, load_virtual
from ..sfm.colmap_adapter import read_model
from ..workspace import Workspace
from .occluder import load_scene_mesh

log = logging.getLogger(__name__)

ANCHORS = ("origin", "base")
SURFACE_FIT_PX = 30.0
"""Radius, in pixels of the --at photo, of the mesh patch the hit is refined on (`render.placement.refine_hit`):
wide enough to average a reconstruction's millimetre noise, small against the surfaces objects stand on."""


@dataclass(frozen=True)
class PlacementRequest:
    """The placement options of one object; None = not given.

    With `at`, the OBJ conventions default to y up (what Blender, Maya and most downloaded OBJ files use);
    without it they default to z up, metres: the OBJ's coordinates are scene coordinates.
    """

    at: AtPixel | AtPoint | None = None
    yaw_deg: float | None = None
    obj_up: str | None = None
    obj_units: str | None = None
    anchor: str | None = None

    @property
    def given(self) -> bool:
        return any(v is not None for v in (self.at, self.yaw_deg, self.obj_up, self.obj_units, self.anchor))

    def conventions(self) -> tuple[str, str]:
        """(obj_up, obj_units) after the defaults."""
        return self.obj_up or ("y" if self.at is not None else "z"), self.obj_units or "m"


@dataclass(frozen=True)
class PhotoView:
    """A reconstructed photo: its camera (COLMAP pixel convention, working-copy size), cam_from_world (4, 4)
    in the scene frame, the working copy's path and the scale from the photo file's pixels to the camera's."""

    name: str
    camera: Camera
    cam_from_world: np.ndarray
    image_path: Path
    source_size: tuple[int, int]
    scale: float


def photo_view(ws: Workspace, name: str, what: str) -> PhotoView:
    """The reconstructed photo `name` (its file name as imported); InputError naming `what` when it is not in
    the reconstruction."""

    model_dir = ws.scene_model_dir
    if not model_dir.is_dir():
        raise InputError(f"{what}: workspace {ws.root} has no reconstruction; run `occlusar reconstruct` first")
    model = read_model(model_dir)
    by_name = {im.name: im for im in model.images.values()}
    im = by_name.get(name)
    if im is None:  # a path or another folder's spelling of a registered name
        same = [n for n in by_name if Path(n).name == Path(name).name]
        im = by_name[same[0]] if len(same) == 1 else None
    if im is None:
        names = sorted(by_name)
        shown = ", ".join(names[:4]) + (f", ... ({len(names)} in all)" if len(names) > 4 else "")
        raise InputError(f"{what}: photo {name} is not in the reconstruction in {ws.root} (registered: {shown})")
    cam = model.cameras[im.camera_id]
    camera = camera_from_colmap(cam.model, cam.params, cam.width, cam.height)
    source, scale = (cam.width, cam.height), 1.0
    info = _image_info(ws, im.name)
    if info and info.get("source_width") and info.get("width"):
        source = (int(info["source_width"]), int(info["source_height"]))
        scale = cam.width / source[0]
    return PhotoView(im.name, camera, np.asarray(im.cam_from_world, np.float64), ws.images_dir / im.name, source, scale)


def _image_info(ws: Workspace, name: str) -> dict | None:
    try:
        rows = json.loads(ws.image_list_path.read_text())
    except (OSError, ValueError):
        return None
    return next((r for r in rows if isinstance(r, dict) and r.get("name") == name), None)


def anchor_point(ws: Workspace, at: AtPixel | AtPoint, mesh) -> np.ndarray:
    """The scene point (3,) that `at` names: given, or the nearest hit of the pixel's ray on `mesh`
    (trimesh.Trimesh, scene frame). InputError naming the photo and pixel when the pixel is off the photo or
    its ray hits no surface."""
    if isinstance(at, AtPoint):
        return np.asarray(at.xyz, dtype=np.float64)
    view = photo_view(ws, at.photo, f"--at {at}")
    w, h = view.source_size
    if not pixel_in_image(at.uv, w, h):
        raise InputError(f"--at {at}: pixel ({at.uv[0]:g}, {at.uv[1]:g}) is outside photo {view.name} ({w}x{h})")
    uv = np.asarray(at.uv, dtype=np.float64) * view.scale  # COLMAP's convention scales exactly
    origin, direction = pixel_ray(view.camera.K_colmap, view.cam_from_world, uv, view.camera.dist_array)
    hit = ray_mesh_hit(np.asarray(mesh.vertices), np.asarray(mesh.faces), origin, direction)
    if hit is None:
        raise InputError(
            f"--at {at}: the ray of pixel ({at.uv[0]:g}, {at.uv[1]:g}) of photo {view.name} "
            "hits no surface of the scene mesh"
        )
    t_hit, _, face = hit
    f = float(np.mean(np.diag(view.camera.K_colmap)[:2]))
    t = refine_hit(
        mesh.vertices,
        mesh.vertex_normals,
        origin,
        direction,
        t_hit,
        mesh.face_normals[face],
        t_hit * SURFACE_FIT_PX / f,
    )
    log.debug("--at %s: scene point %s at %.3f along the ray", at, np.round(origin + t * direction, 4), t)
    return origin + t * direction


def resolve_placements(
    ws: Workspace,
    virtual: list[Path],
    placements: list[Placement],
    requests: list[PlacementRequest],
    mesh_override: Path | None = None,
) -> list[Placement]:
    """The final placement of every object: `placements` (the --position/--rotation/--scale/--placement
    options) composed with its request (`render.placement.scene_from_object`). Objects without a request
    keep theirs unchanged; the scene mesh is loaded only when a pixel is ray cast."""
    if not any(r.given for r in requests):
        return placements
    if any(r.obj_units not in (None, "m") for r in requests):
        _warn_if_not_metric(ws)
    mesh, anchors = None, {}
    out = []
    for path, pl, req in zip(virtual, placements, requests):
        if not req.given:
            out.append(pl)
            continue
        if req.anchor is not None and req.anchor not in ANCHORS:
            raise InputError(f"--anchor must be one of {', '.join(ANCHORS)}, got {req.anchor!r}")
        anchor = None
        if req.at is not None:
            key = str(req.at)
            if key not in anchors:
                if isinstance(req.at, AtPixel) and mesh is None:
                    mesh, _ = load_scene_mesh(ws, mesh_override)
                anchors[key] = anchor_point(ws, req.at, mesh)
            anchor = anchors[key]
        bounds = _obj_bounds(path) if req.anchor == "base" else None
        up, units = req.conventions()
        M = scene_from_object(pl.world_from_object(), anchor, req.yaw_deg or 0.0, up, units, bounds=bounds)
        out.append(Placement(matrix=tuple(map(tuple, M))))
    return out


def _obj_bounds(path: Path) -> np.ndarray:

    return np.asarray(load_virtual(path).scene.bounds, dtype=np.float64)


def _warn_if_not_metric(ws: Workspace) -> None:
    """--obj-units converts to metres: say so when the scene frame has no metric scale."""
    try:
        frame = json.loads(ws.scene_frame_path.read_text())
        source, units = frame.get("source"), frame.get("stats", {}).get("units")
    except (OSError, ValueError, AttributeError):
        return  # no alignment stage: a workspace built from known cameras
    if source in ("none", "auto") and units != "metres":  # a marker, control points, --align-to, a known distance
        log.warning(
            "the scene is in reconstruction units (no --marker-size, --gcp or --known-distance "
            "at reconstruct): --obj-units converts to metres, so the objects' size is arbitrary here"
        )
