"""`composite --preview`: one image of the placed objects, occluded by the scene, instead of the video.

The image is the first --at photo (a reconstructed photo, with its own pose and camera) or, without one,
the first frame of the video with its pose from --poses-in or the tracker; it is composited as the frame
loop composites a frame (`composite.frames.composite_one`), with the light pass when the light or the
shadows are asked for (`--light`, `--shadows`: the objects shaded by the scene's light, their shadows on the
image), without the other per-frame passes.

The PNG carries a marker (`PREVIEW_MARK`, a tEXt chunk): a file with it was written by --preview and is
replaced by the next preview (placements are tried one after the other); any other existing file needs
--overwrite, like the composite's other outputs (`composite.outputs.claim_outputs`).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from PIL import Image, PngImagePlugin, UnidentifiedImageError

from ..atomic import atomic_path
from ..errors import InputError, StageFailed
from ..render.placement import AtPixel
from ..video_io import is_rgbd_folder
from .config import CompositeConfig
from .frames import FrameCompositor, Tally, composite_one, frame_setup
from .inputs import load_objects, resolve_inputs, resolve_target
from .light_pass import LightPass, resolve_light
from .occluder import load_occluder
from .outputs import claim_outputs
from .passes import FrameState, PassRun
from .placement import photo_view

PREVIEW_MARK = ("Software", "occlusar composite --preview")
"""(key, value) of the PNG text chunk that marks an image written by --preview."""


def written_by_preview(path: Path) -> bool:
    """Whether `path` is a PNG that --preview wrote (it carries `PREVIEW_MARK`)."""
    try:
        with Image.open(path) as im:
            return im.format == "PNG" and im.info.get(PREVIEW_MARK[0]) == PREVIEW_MARK[1]
    except (OSError, UnidentifiedImageError, ValueError):
        return False


def write_preview(path: Path, rgb: np.ndarray) -> None:
    """Write `rgb` (H, W, 3) uint8 as a PNG carrying `PREVIEW_MARK`, renamed into place when complete."""
    info = PngImagePlugin.PngInfo()
    info.add_text(*PREVIEW_MARK)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        Image.fromarray(np.ascontiguousarray(rgb)).save(tmp, format="PNG", pnginfo=info)


def run_preview(cfg: CompositeConfig, renderer=None) -> dict:
    """Write the preview image `cfg.preview` (PNG); returns what to report (image, view, visible pixels,
    objects outside the view)."""
    if is_rgbd_folder(cfg.video):
        raise InputError("--preview needs a photo reconstruction; an RGB-D folder has no photos to preview on")
    out = Path(cfg.preview)
    if out.suffix.lower() != ".png":
        raise InputError(f"--preview {out}: the preview is a PNG image; give a .png name")
    target = resolve_target(cfg)
    ws = target.ws
    claim_outputs(ws, cfg, preview=True, written={out} if written_by_preview(out) else set())
    photo = next((r.at.photo for r in cfg.placement_requests if isinstance(r.at, AtPixel)), None)
    objects = load_objects(cfg, target.placements)
    if photo is not None:
        view = photo_view(ws, photo, "--preview")
        bgr = cv2.imread(str(view.image_path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(f"--preview: cannot read the working copy {view.image_path} of photo {view.name}")
        rgb, cfw, camera, seen = bgr[..., ::-1].copy(), view.cam_from_world, view.camera, f"photo {view.name}"
    else:
        inputs = resolve_inputs(cfg, target)
        poses, camera = inputs.pose_source()
        frames = iter(inputs.src.frames())
        _, _, rgb = next(frames)
        frames.close()
        cfw = poses.cam_from_world(0, rgb)
        if cfw is None:
            raise StageFailed(
                f"--preview: the first frame of {cfg.video} has no pose (not localised in the "
                "reconstruction); preview on a photo with --at PHOTO:u,v"
            )
        seen = f"frame 0 of {cfg.video}"
    h, w = rgb.shape[:2]
    camera = camera.scaled_to(w, h, "the preview camera")
    occluder = load_occluder(ws, cfg.mesh, cfg.occluder_faces)[0] if cfg.occlusion else None
    light, source = resolve_light(cfg.light, cfg.light_dir, getattr(ws, "root", None))
    if light is not None or cfg.shadows:
        frame, mask, in_view = _lit(
            cfg, camera, rgb, cfw, objects, occluder, LightPass(light, source, cfg.shadows), renderer
        )
    else:
        frame, mask, in_view = composite_one(cfg, camera, rgb, cfw, objects, occluder, renderer)
    write_preview(out, frame)
    never = [o.name for o in objects if o.name not in in_view]
    return {
        "image": out,
        "view": seen,
        "visible virtual pixels": int(np.count_nonzero(mask)),
        "objects outside the view": ", ".join(never) or "none",
    }


def _lit(cfg: CompositeConfig, camera, rgb: np.ndarray, cfw: np.ndarray, objects, occluder, light: LightPass, renderer):
    """`composite_one` with the light pass around the compositing step, as the frame loop runs it:
    (frame (H, W, 3) uint8, mask (H, W) uint8, names of the objects in view)."""
    h, w = rgb.shape[:2]
    K, dist = camera.K_colmap, camera.dist_array
    setup = frame_setup(cfg, K, dist, w, h, objects, occluder, renderer)
    tally = Tally([o.name for o in objects])
    try:
        light.start(PassRun(cfg, K, dist, w, h, objects, occluder, setup))
        state = FrameState(0, 0.0, rgb, cfw)
        light.before(state)
        step = FrameCompositor(setup.occ, setup.bias, setup.one_pass, cfg.occlusion, False, setup.warp)
        state.rendered = step.render(cfw, tally)  # the light pass reads the half-covered pixels off it
        state.out, state.mask, state.plain = step.finish(state.rgb, state.rendered, tally)
        light.after(state)
    finally:
        setup.occ.close()
    mask = np.zeros((h, w), np.uint8) if state.mask is None else state.mask
    return state.out, mask, {k for k, v in tally.seen.items() if v}
