"""One frame of the composite: render the objects and the occluder at the frame's pose, blend them in.

`FrameCompositor` is one frame's work (the frame loop, `composite.run.composite_frames`, calls it once per
frame; `composite_one` calls it for the --preview image); `Tally` counts what the frames showed. Frames
without a pose pass through unchanged and are counted.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..errors import InputError
from ..render.composite import DepthBias, OcclusionRenderer, blend_patches, composite_frame
from ..render.distortion import LensWarp
from ..render.edge_refine import EdgeRefine, refine_patch
from ..render.threads import TIMED
from ..render.virtual import VirtualObject
from .config import CompositeConfig

log = logging.getLogger(__name__)


@dataclass
class Tally:
    """Counters and timings of one run."""

    names: list[str]
    frames: int = 0
    lost: int = 0
    in_view: int = 0
    visible: int = 0
    roi_px: int = 0
    visible_px: int = 0
    seen: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=lambda: dict.fromkeys(TIMED, 0.0))

    def __post_init__(self):
        self.seen = dict.fromkeys(self.names, 0)


class FrameCompositor:
    """One frame: the composited frame, its mask (None = nothing drawn) and, if asked, the no-occlusion frame."""

    def __init__(
        self,
        occ: OcclusionRenderer,
        bias: DepthBias,
        one_pass: bool,
        occlusion: bool,
        want_plain: bool,
        warp=None,
        refine: EdgeRefine | None = None,
        objects_depth: bool = True,
    ):
        self.occ, self.bias, self.one_pass, self.occlusion, self.want_plain = occ, bias, one_pass, occlusion, want_plain
        # the objects' depth read back for the passes after the blend (`OcclusionRenderer.latest`); a pass that
        # finds it missing draws it itself
        self.objects_depth = objects_depth
        self.warp = warp
        # occlusion edges snapped to the frame's edges (depth-mask path; needs the scene and the unoccluded patches)
        self.refine = refine if one_pass and occlusion and occ.has_scene else None

    def _patches(self, cfw: np.ndarray, occlusion: bool, depth: bool = True) -> list:
        return self._warped(self.occ.render_occluded(cfw, self.bias.rel, occlusion=occlusion, depth=depth))

    def _warped(self, patches: list) -> list:
        """The patches through the lens warp (those it drops left out), or as they are for a pinhole camera."""
        if self.warp is not None:
            patches = [q for q in (self.warp.warp(p) for p in patches) if q is not None]
        return patches

    def __call__(self, rgb: np.ndarray, cfw: np.ndarray | None, tally: Tally):
        return self.finish(rgb, self.render(cfw, tally), tally)

    def render(self, cfw: np.ndarray | None, tally: Tally) -> Rendered | None:
        """The frame's renders (the GL part, in the thread that owns the renderer); None without a pose."""
        if cfw is None:
            return None
        c = time.perf_counter()
        plain_layers = plain_patches = layers = None
        if self.one_pass:
            # with a pass without the scene to follow, this one's depth is not read: the later passes that
            # read the objects' depth (`OcclusionRenderer.latest`) find the last render's
            plain_follows = self.want_plain or self.refine is not None
            if plain_follows and self.occlusion:  # the objects drawn once for both (the same pixels)
                patches, plain_patches = self.occ.render_occluded_and_plain(cfw, self.bias.rel, self.objects_depth)
                patches, plain_patches = self._warped(patches), self._warped(plain_patches)
                plain_patches = plain_patches if patches else None
            else:
                patches = self._patches(cfw, self.occlusion, depth=not plain_follows)
                if patches and plain_follows:
                    plain_patches = self._patches(cfw, False, self.objects_depth)
        else:
            layers = plain_layers = self.occ.render(cfw, occlusion=self.occlusion)
            patches = [layers] if layers is not None else []
        tally.seconds["rendering"] += time.perf_counter() - c
        band = self.refine.sizes(self.occ.height)[1] if self.refine is not None else 0
        return Rendered(patches, plain_patches, layers, plain_layers, self.occ.latest, band)

    def finish(self, rgb: np.ndarray, r: Rendered | None, tally: Tally):
        """The frame (H, W, 3) from its renders (`render`): edge snapping, blending, counting; returns the
        composited frame, its mask (None = nothing drawn) and the no-occlusion frame (or None)."""
        sec = tally.seconds
        if r is None:
            tally.lost += 1
            return rgb, None, rgb
        patches, plain_patches, layers, plain_layers = r.patches, r.plain_patches, r.layers, r.plain_layers
        if patches and self.one_pass and self.refine is not None:
            c = time.perf_counter()
            patches = [refine_patch(rgb, p, q, self.refine) for p, q in zip(patches, plain_patches, strict=True)]
            sec["edge_refine"] = sec.get("edge_refine", 0.0) + time.perf_counter() - c
        if not patches:
            return rgb, None, rgb
        c = time.perf_counter()
        tally.in_view += 1
        for name in patches[0].in_view:
            tally.seen[name] += 1
        if self.one_pass:
            lost: list = []
            frame, mask = blend_patches(rgb, patches, half_lost=lost)
            r.half_lost = tuple(np.concatenate(c) for c in zip(*lost)) if lost else None
        else:
            frame, mask = composite_frame(
                rgb, layers.rgb, layers.depth, layers.real_depth, self.bias, layers.alpha, layers.roi
            )
        plain = None
        if plain_patches is not None and self.want_plain:
            plain = blend_patches(rgb, plain_patches)[0]
        elif self.want_plain:
            plain = composite_frame(
                rgb, plain_layers.rgb, plain_layers.depth, None, self.bias, plain_layers.alpha, plain_layers.roi
            )[0]
        tally.roi_px += sum((p.roi[2] - p.roi[0]) * (p.roi[3] - p.roi[1]) for p in patches)
        n_visible = int(np.count_nonzero(mask))
        tally.visible_px += n_visible
        tally.visible += n_visible > 0
        sec["compositing"] += time.perf_counter() - c
        return frame, mask, plain


@dataclass
class Rendered:
    """One frame's renders (`FrameCompositor.render`): the depth-mask path's patches (and those without the
    scene, for edge snapping and the comparison), or the depth-test path's layers."""

    patches: list
    plain_patches: list | None
    layers: object | None
    plain_layers: object | None
    latest: tuple | None = None
    """`OcclusionRenderer.latest` right after these renders (the renderer's own holds a later frame's once
    the GL thread has moved on)."""
    band_px: int = 0
    """The edge snapping's band (`EdgeRefine.sizes`), 0 without it."""
    half_lost: tuple[np.ndarray, np.ndarray] | None = None
    """After `finish`: the frame's (ys, xs) of the pixels half covered by the objects that the mask's tie
    rule left out (`render.composite.blend_patches`), None for none. The mask is the matte; a pass that
    recolours the objects' pixels or keeps them from a shadow counts these as the objects' too."""

    def drawn(self, mask_threshold: int = 128) -> list[tuple[tuple[int, int, int, int], np.ndarray]]:
        """Where the frame's mask can be, known before the blend: (roi, (h, w) bool) pairs. The visible
        coverage's pixels (`mask_threshold`) or, with the patches without the scene, those within the edge
        snapping's band of them that the objects cover without the scene (snapping moves an edge only in its
        band, never above that coverage); the depth-test path's, its virtual depth. Pinhole frames."""
        import cv2

        if self.layers is not None:
            return [(self.layers.roi, self.layers.depth > 0)]
        out = [(p.roi, p.alpha >= mask_threshold) for p in self.patches]
        if self.plain_patches is None:
            return out
        if len(self.plain_patches) != len(out):  # not one to one (a lens warp dropped one): all they cover
            return [(q.roi, q.alpha >= mask_threshold) for q in self.plain_patches]
        k = np.ones((2 * self.band_px + 1,) * 2, np.uint8)
        return [
            (roi, (cv2.dilate(vis.astype(np.uint8), k) > 0) & (q.alpha >= mask_threshold))
            for (roi, vis), q in zip(out, self.plain_patches, strict=True)
        ]


SCALE_WARN = 1e3
"""An object this many times larger or smaller than the scene mesh is warned about (wrong units?)."""


def warn_out_of_scale(objects: list[VirtualObject], hulls: list[np.ndarray], scene_bounds: np.ndarray) -> None:
    """Warn about objects whose size is absurd next to the scene's: (M, 3) hull vertices, (2, 3) scene bounds."""
    scene = float(np.linalg.norm(scene_bounds[1] - scene_bounds[0])) or 1.0
    for o, hull in zip(objects, hulls):
        ratio = float(np.linalg.norm(hull.max(0) - hull.min(0))) / scene
        if ratio > SCALE_WARN or 0 < ratio < 1 / SCALE_WARN:
            log.warning(
                "virtual object %s is %.3g times the size of the scene: wrong units or --scale? (beyond "
                "the depth range it is not drawn, with the camera inside it only faces towards the "
                "camera show)",
                o.name,
                ratio,
            )


def choose_occlusion_pass(cfg: CompositeConfig, bias: DepthBias, distorted: bool) -> bool:
    """True for the depth-mask path (render_occluded), False for the depth-test path (render)."""
    if cfg.occlusion_pass not in ("depth-mask", "depth-test"):
        raise InputError(f"unknown occlusion pass {cfg.occlusion_pass!r}: choose depth-mask or depth-test")
    if distorted:
        if cfg.occlusion_pass == "depth-test" or bias.abs_m != 0.0:
            log.warning("lens distortion is handled by the depth-mask pass only (relative bias); using it")
        return True
    if cfg.occlusion and cfg.occlusion_pass == "depth-mask" and bias.abs_m != 0.0:
        log.info("an absolute depth bias needs the depth-test pass; using it")
    return not cfg.occlusion or (cfg.occlusion_pass == "depth-mask" and bias.abs_m == 0.0)


@dataclass
class FrameSetup:
    """What every frame of a run shares: the renderer of the objects and occluder, the depth bias, the lens
    warp (None for a pinhole camera) and the occlusion pass (`one_pass`: the depth-mask path)."""

    occ: OcclusionRenderer
    bias: DepthBias
    warp: LensWarp | None
    one_pass: bool

    def compositor(self, cfg: CompositeConfig, want_plain: bool, refine: bool) -> FrameCompositor:
        """The per-frame step; `want_plain`: also the frame without occlusion; `refine`: edge snapping. The
        objects' depth is read back for the moving occluders' pass only (`moving` off: not read)."""
        refine = EdgeRefine() if refine else None
        objects_depth = cfg.moving != "off"
        return FrameCompositor(
            self.occ, self.bias, self.one_pass, cfg.occlusion, want_plain, self.warp, refine, objects_depth
        )


def frame_setup(
    cfg: CompositeConfig,
    K: np.ndarray,
    dist: np.ndarray | None,
    width: int,
    height: int,
    objects: list[VirtualObject],
    occluder,
    renderer=None,
) -> FrameSetup:
    """The FrameSetup of frames `width` x `height` seen by camera K (3, 3) (COLMAP pixel convention) with
    distortion `dist` (k1, k2, p1, p2; None = none); `occluder`: trimesh of the scene or None. Close
    `.occ` when done."""
    bias = DepthBias(cfg.depth_bias_abs, cfg.depth_bias_rel)
    warp = None
    if dist is not None and np.any(np.abs(dist) > 1e-6):
        warp = LensWarp(K, dist, width, height)
    one_pass = choose_occlusion_pass(cfg, bias, warp is not None)
    rK, (rw, rh) = (K, (width, height)) if warp is None else (warp.canvas_K, warp.canvas_size)
    occ = OcclusionRenderer(rK, rw, rh, objects, occluder if cfg.occlusion else None, renderer)
    return FrameSetup(occ, bias, warp, one_pass)


def composite_one(
    cfg: CompositeConfig, camera: Camera, rgb: np.ndarray, cam_from_world: np.ndarray, objects, occluder, renderer=None
) -> tuple[np.ndarray, np.ndarray, set]:
    """One image (H, W, 3) uint8 composited as the frame loop does it: (frame, mask (H, W) uint8, names of the
    objects in view)."""
    h, w = rgb.shape[:2]
    setup = frame_setup(cfg, camera.K_colmap, camera.dist_array, w, h, objects, occluder, renderer)
    tally = Tally([o.name for o in objects])
    try:
        step = FrameCompositor(setup.occ, setup.bias, setup.one_pass, cfg.occlusion, False, setup.warp)
        frame, mask, _ = step(rgb, cam_from_world, tally)
    finally:
        setup.occ.close()
    mask = np.zeros((h, w), np.uint8) if mask is None else mask
    return frame, mask, {k for k, v in tally.seen.items() if v}
