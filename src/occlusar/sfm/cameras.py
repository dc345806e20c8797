"""Camera init stage: group the photos into cameras and set each camera's initial intrinsics.

Photos share one camera when they come from the same device at the same size and zoom (EXIF make,
model, focal length in mm, working-copy resolution). The focal prior comes from EXIF (see
`images._focal_prior_px`); without EXIF COLMAP's guess of 1.2 x the longer side is used, unmarked.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

from ..atomic import write_json
from ..camera import COLMAP, Camera
from ..errors import InputError
from ..workspace import Workspace
from .colmap_adapter import CAMERA_MODELS
from .images import ImageInfo, ImportResult

log = logging.getLogger(__name__)

STAGE = "camera_init"
UPSTREAM = {"images": "image_import"}
CAMERA_MODES = ("auto", "single", "per_image")
DEFAULT_FOCAL_FACTOR = 1.2  # COLMAP's default focal guess, x the longer image side


@dataclass(frozen=True)
class CameraInitConfig:
    """Options of the camera init stage."""

    camera_model: str = "SIMPLE_RADIAL"
    """COLMAP camera model: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL or OPENCV."""
    camera_mode: str = "auto"
    """auto: one camera per device/size/zoom; single: one camera for all; per_image: one each."""
    intrinsics: Camera | None = None
    """Known camera of every photo (`camera.parse_intrinsics`; bare numbers in pixels of the original
    photos, OpenCV's pixel convention); scaled to the working copies. Overrides EXIF."""


@dataclass(frozen=True)
class CameraGroup:
    """Photos sharing one camera, with its initial parameters (working-copy pixels)."""

    model: str
    width: int
    height: int
    params: tuple[float, ...]
    prior_focal: bool
    """True when the focal length comes from EXIF, not from the default guess."""
    images: tuple[str, ...]
    device: str = ""


@dataclass(frozen=True)
class CameraInitResult:
    groups: tuple[CameraGroup, ...]
    path: Path
    skipped: bool = False


def group_cameras(images: list[ImageInfo], cfg: CameraInitConfig) -> list[CameraGroup]:
    """Camera groups of the imported photos (pure function: no disk)."""
    if cfg.camera_model not in CAMERA_MODELS:
        raise InputError(f"unknown camera model {cfg.camera_model!r}; choose one of {', '.join(CAMERA_MODELS)}")
    if cfg.camera_mode not in CAMERA_MODES:
        raise InputError(f"unknown camera mode {cfg.camera_mode!r}; choose one of {', '.join(CAMERA_MODES)}")
    keys: dict[tuple, list[ImageInfo]] = {}
    for im in images:
        if cfg.camera_mode == "per_image":
            key = (im.name,)
        elif cfg.camera_mode == "single":
            key = ()
        else:
            key = (im.make, im.model, im.focal_mm, im.width, im.height)
        keys.setdefault(key, []).append(im)
    if cfg.camera_mode == "single" and len({(i.width, i.height) for i in images}) > 1:
        raise InputError("--camera-mode single needs photos of one size; these differ (use auto)")
    return [_group(members, cfg.camera_model, cfg.intrinsics) for members in keys.values()]


def _group(members: list[ImageInfo], model: str, intrinsics: Camera | None) -> CameraGroup:
    first = members[0]
    if intrinsics is not None:
        cam = (
            intrinsics.scaled_to(first.width, first.height, "--intrinsics")
            if intrinsics.size
            else intrinsics.scaled_by(first.scale)
        )  # bare numbers are for the original photos
        params, prior = CAMERA_MODELS[model](*cam.params(COLMAP)), True
    else:
        focals = [m.focal_px for m in members if m.focal_px]
        prior = bool(focals)
        f = sum(focals) / len(focals) if prior else DEFAULT_FOCAL_FACTOR * max(first.width, first.height)
        params = CAMERA_MODELS[model](f, f, first.width / 2.0, first.height / 2.0)
    device = " ".join(s for s in (first.make, first.model) if s)
    return CameraGroup(
        model,
        first.width,
        first.height,
        tuple(round(p, 4) for p in params),
        prior,
        tuple(m.name for m in members),
        device,
    )


def run_camera_init(
    ws: Workspace, cfg: CameraInitConfig, imported: ImportResult, force: bool = False
) -> CameraInitResult:
    """Write `ws.cameras_path` with the camera groups of the imported photos."""
    with ws.run_stage(STAGE, cfg, upstream=UPSTREAM, force=force) as st:
        if st.skipped:
            groups = tuple(_load_group(d) for d in json.loads(ws.cameras_path.read_text()))
            return CameraInitResult(groups, ws.cameras_path, skipped=True)
        groups = tuple(group_cameras(list(imported.images), cfg))
        for g in groups:
            src = "given" if cfg.intrinsics else "EXIF" if g.prior_focal else "default guess"
            log.info(
                "camera %s %dx%d %s: f=%.1f px (%s), %d photos",
                g.device or "(no EXIF)",
                g.width,
                g.height,
                g.model,
                g.params[0],
                src,
                len(g.images),
            )
        write_json(ws.cameras_path, [asdict(g) for g in groups])
        st.outputs = {"cameras": ws.cameras_path}
        st.stats = {"cameras": len(groups), "with_exif_focal": sum(g.prior_focal for g in groups)}
    return CameraInitResult(groups, ws.cameras_path)


def _load_group(d: dict) -> CameraGroup:
    return CameraGroup(**{**d, "params": tuple(d["params"]), "images": tuple(d["images"])})
