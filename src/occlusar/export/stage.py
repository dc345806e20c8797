"""The export stage: a pose file, the workspace's scene mesh and placed objects -> files for other tools.

`run_export(ws, cfg)` reads the poses (TUM, as `track` and `composite --poses` write them), the frames'
camera and the scene mesh, then writes each requested output (`blender_script`, `nuke_chan`, `gltf`,
`nerfstudio`), every one under a temporary name renamed into place. With `save_blend` it runs Blender on
the script to write the .blend. The run is recorded as the workspace's "export" stage (always rerun: its
outputs live outside the workspace and cost seconds).
"""

from __future__ import annotations

import logging
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from ..camera import Camera
from ..composite.inputs import workspace_camera as cam
from ..errors import InputError, StageFailed
from ..light.stage import light_path
from ..poses_io import read_tum_camera
from ..render.virtual import Placement
from ..workspace import Workspace, fingerprint_files
from .cameras import DEFAULT_SENSOR_MM, blender_lens, vertical_fov_deg
from .light import resolve_export_light
from .nerfstudio import IMAGES_DIR
from .scene import ExportScene, PlacedObject, frame_units, frames_camera, read_track, scene_mesh

log = logging.getLogger(__name__)

STAGE = "export"
BLENDER_TIMEOUT_S = 600


@dataclass
class ExportConfig:
    """Options of `occlusar export`; `placements` are final (composite's placement options resolved)."""

    poses: Path
    video: Path | None = None
    virtual: list[Path] = field(default_factory=list)
    placements: list[Placement] = field(default_factory=list)
    mesh: Path | None = None
    intrinsics: Camera | None = None
    fps: float | None = None
    blender: Path | None = None
    save_blend: Path | None = None
    shadow_catcher: bool = False
    chan: Path | None = None
    gltf: Path | None = None
    transforms: Path | None = None
    sensor_width_mm: float = DEFAULT_SENSOR_MM
    overwrite: bool = False
    light: str = "auto"
    """The scene's light for Blender and glTF: auto (the workspace's light.json, when the light stage ran),
    none, or a light.json file (`export.light`)."""
    moving_masks: Path | None = None
    """composite --moving-masks folder: the Blender script's compositor shows the plate where its mattes are."""

    def outputs(self) -> dict[str, Path]:
        return {
            k: Path(v)
            for k, v in (
                ("blender", self.blender),
                ("blend", self.save_blend),
                ("chan", self.chan),
                ("gltf", self.gltf),
                ("transforms", self.transforms),
            )
            if v is not None
        }


@dataclass(frozen=True)
class ExportResult:
    outputs: dict[str, Path]
    stats: dict


def run_export(ws: Workspace, cfg: ExportConfig) -> ExportResult:
    """Write every output `cfg` asks for; InputError before any work on a bad input or a taken output."""
    outputs = cfg.outputs()
    if "blend" in outputs and "blender" not in outputs:
        raise InputError("--save-blend needs --blender (the script that builds the .blend)")
    if not outputs:
        raise InputError("nothing to export: give --blender, --chan, --gltf or --transforms")
    _claim(outputs, cfg)
    blender_exe = _blender_exe() if "blend" in outputs else None
    scene = build_scene(ws, cfg)
    inputs = {
        "poses": fingerprint_files([cfg.poses]),
        "mesh": fingerprint_files([scene.mesh]) if scene.mesh else None,
        "virtual": fingerprint_files(cfg.virtual) if cfg.virtual else None,
    }
    config = {
        k: (str(v) if isinstance(v, Path) else v)
        for k, v in vars(cfg).items()
        if k not in ("intrinsics", "placements", "virtual")
    }
    config.update(
        virtual=[str(v) for v in cfg.virtual], placements=[p.world_from_object().tolist() for p in cfg.placements]
    )
    with ws.run_stage(STAGE, config, inputs, force=True) as st:
        stats = write_outputs(scene, cfg, blender_exe)
        st.outputs = {k: v.resolve() for k, v in outputs.items()}
        st.stats = stats
    return ExportResult(outputs, stats)


def build_scene(ws: Workspace, cfg: ExportConfig) -> ExportScene:
    """The ExportScene of `cfg`: poses with the frames' camera, the scene mesh, the placed objects."""
    src = None
    if cfg.video is not None:
        from ..video_io import open_frames

        src = open_frames(cfg.video, cfg.fps or 30.0)

    def workspace_camera():

        return cam(ws, src)

    recorded = None if cfg.intrinsics is not None else read_tum_camera(cfg.poses)
    camera = frames_camera(cfg.intrinsics, None if src is None else (src.width, src.height), workspace_camera, recorded)
    camera_from = (
        "--intrinsics"
        if cfg.intrinsics is not None
        else f"the poses file {cfg.poses}"
        if recorded is not None
        else "the workspace camera"
    )
    track = read_track(
        cfg.poses,
        camera,
        None if src is None else src.count,
        cfg.fps or (None if src is None or src.is_folder else src.fps),
    )
    # only the Blender scene and the glTF hold the mesh: a camera-only export needs none
    mesh, textured = scene_mesh(ws, cfg.mesh) if (cfg.blender or cfg.gltf) else (None, False)
    if any(camera.dist):
        log.warning(
            "the frames' camera has lens distortion (k1 k2 p1 p2 = %s): the Blender, Nuke and glTF cameras "
            "are pinhole, so undistort the plate for them (transforms.json carries it)",
            " ".join(f"{v:g}" for v in camera.dist),
        )
    placements = cfg.placements or [Placement()] * len(cfg.virtual)
    objects = [PlacedObject(Path(v).stem, Path(v), p.world_from_object()) for v, p in zip(cfg.virtual, placements)]
    for o in objects:
        if not o.path.is_file():
            raise InputError(f"virtual object {o.path} does not exist")
    metric, source = frame_units(ws)
    light, light_source = (
        resolve_export_light(cfg.light, light_path(ws)) if (cfg.blender or cfg.gltf) else (None, "none")
    )
    return ExportScene(track, mesh, textured, cfg.video, objects, metric, source, camera_from, light, light_source)


def moving_mattes(folder: Path, n_frames: int) -> list[Path]:
    """The mattes of composite --moving-masks in `folder` (000000.png ...), one per frame of the track;
    InputError naming the problem (no such folder, no PNG, another count of frames)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"--moving-masks {folder} is not a folder (composite --moving-masks writes one)")
    pngs = sorted(folder.glob("*.png"))
    if not pngs:
        raise InputError(f"--moving-masks {folder} holds no PNG mattes")
    if len(pngs) != n_frames:
        raise InputError(f"--moving-masks {folder} holds {len(pngs)} mattes but the poses have {n_frames} frames")
    return pngs


def write_outputs(scene: ExportScene, cfg: ExportConfig, blender_exe: str | None = None) -> dict:
    """Write the outputs; returns stats (frames, keys, lens)."""
    tr = scene.track
    mattes = moving_mattes(cfg.moving_masks, len(tr.times)) if cfg.moving_masks is not None else None
    lens = blender_lens(tr.camera, cfg.sensor_width_mm)
    stats = {
        "frames": len(tr.times),
        "frames_with_pose": int(tr.tracked.sum()),
        "fps": round(tr.fps, 4),
        "mesh": None if scene.mesh is None else str(scene.mesh),
        "mesh_textured": scene.mesh_textured,
        "objects": len(scene.objects),
        "units": "metres" if scene.metric else "reconstruction units",
        "scene_frame": scene.frame_source,
        "intrinsics_colmap": [round(v, 4) for v in tr.camera.params()],
        "intrinsics_from": scene.camera_from,
        "size": list(tr.camera.size),
        "vfov_deg": round(vertical_fov_deg(tr.camera), 6),
        "blender_lens_mm": round(lens.lens_mm, 6),
        "blender_shift": [round(lens.shift_x, 6), round(lens.shift_y, 6)],
        "light": scene.light_source,
        "light_keys": [] if scene.light is None else [k.kind for k in scene.light.keys],
    }
    if cfg.blender is not None:
        from .blender_script import script_data, write_blender_script

        write_blender_script(
            cfg.blender, script_data(scene, cfg.save_blend, cfg.shadow_catcher, cfg.sensor_width_mm, mattes)
        )
        if cfg.save_blend is not None:
            run_blender(blender_exe, cfg.blender, cfg.save_blend)
    if cfg.chan is not None:
        from .nuke_chan import write_chan

        stats["chan_frames"] = write_chan(cfg.chan, tr)
    if cfg.gltf is not None:
        from .gltf import write_gltf

        stats["gltf_camera_keys"] = write_gltf(cfg.gltf, scene)
    if cfg.transforms is not None:
        from .nerfstudio import write_transforms

        stats["transforms_frames"] = write_transforms(cfg.transforms, tr, scene.video)
    return stats


def run_blender(exe: str, script: Path, blend: Path) -> None:
    """Run Blender in the background on `script` (which saves `blend`); StageFailed with Blender's last
    error line when it does not."""
    cmd = [exe, "--background", "--factory-startup", "--python-exit-code", "1", "--python", str(script)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=BLENDER_TIMEOUT_S)
    except subprocess.TimeoutExpired as e:
        raise StageFailed(f"blender did not finish the scene in {BLENDER_TIMEOUT_S} s") from e
    if proc.returncode != 0 or not Path(blend).is_file():
        lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if "rror" in ln] or ["(no error line)"]
        raise StageFailed(f"blender could not build {blend} from {script}: {lines[-1].strip()}")


def _blender_exe() -> str:
    exe = shutil.which("blender")
    if exe is None:
        raise InputError(
            "--save-blend runs Blender, which is not installed (`apt-get install blender`, or run "
            "the script in Blender yourself)"
        )
    return exe


_OPTION = {
    "blender": "--blender",
    "blend": "--save-blend",
    "chan": "--chan",
    "gltf": "--gltf",
    "transforms": "--transforms",
    "images": "--transforms' images",
}


def _claim(outputs: dict[str, Path], cfg: ExportConfig) -> None:
    """Refuse an output that exists (unless --overwrite), is a folder, or is an input."""

    inputs = [Path(p).resolve() for p in (cfg.poses, cfg.video, cfg.mesh, *cfg.virtual) if p is not None]
    seen = set()
    if "transforms" in outputs and cfg.video is not None:
        images = outputs["transforms"].parent / IMAGES_DIR
        if images.exists() and not cfg.overwrite:
            raise InputError(
                f"--transforms writes the frames to {images}, which exists; pass --overwrite to "
                "replace it, or write transforms.json to a new folder"
            )
    for key, path in outputs.items():
        what = _OPTION[key]
        full = path.resolve()
        if full in inputs:
            raise InputError(f"{what} {path} is an input of this command; give another name")
        if full in seen:
            raise InputError(f"{what} {path} is given for two outputs")
        seen.add(full)
        if path.is_dir():
            raise InputError(f"{what} {path} is a folder; give a file name")
        if path.exists() and not cfg.overwrite:
            raise InputError(f"{what} {path} exists; pass --overwrite to replace it, or give a new name")
