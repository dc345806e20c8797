"""Per-frame compositing: virtual objects drawn only where they are nearer than the real scene.

Two pieces:

* `composite_frame` (pure numpy): given a frame, a rendered virtual layer (premultiplied colour,
  coverage, depth) and the real scene's depth (a rendered mesh, or a depth sensor), draws the virtual
  pixels that pass the depth test and returns the frame and the visibility mask. The RGB-D path reuses
  it with sensor depth as Z_real.
* `OcclusionRenderer`: renders, for one cam_from_world, the virtual objects in colour and the scene mesh
  into depth only (it never reaches the colour buffer: the "DepthMask" of the original Unity design),
  both restricted to the image region the virtual objects' bounding boxes cover. Two ways:
  `render_occluded` draws the objects together with the scene as a depth mask (transparent black), so
  the GPU's depth test does the occlusion per multisample and `blend_premultiplied` composites the result;
  `render` draws the virtual layer and the scene depth separately (two passes) for `composite_frame`,
  which the no-occlusion comparison, an absolute depth bias and sensor depth need.

Depth test with bias. A virtual pixel is visible where ``Z_virtual < Z_real + bias(Z_real)`` with
``bias = abs_m + rel * Z_real`` (defaults: 0 + 0.5 % of the real depth). A virtual object that rests on
a real surface shares its depth along the contact (or over a whole face, for a rug on the floor); the
bias lets the virtual surface win there instead of flickering between the two (z-fighting). It is
relative by default because a photo reconstruction's scale is arbitrary; 0.5 % is well above the
24-bit depth buffer's resolution at the near/far planes chosen here, and small enough that a real
object 1 cm in front of a virtual one at 2 m still hides it. Z_real = 0 means "no real surface there":
the virtual pixel is visible.

Edges. Rendering is at the frame's own resolution and pixel grid (no resampling). The colour comes out
of pyrender's 4x multisample resolve premultiplied by coverage, so edges are blended as
``rgb + (1 - a) * frame`` without dark or bright halos. In the depth-mask path occlusion edges are
anti-aliased too, and the mask is "visible coverage >= 1/2"; in the two-pass path the occlusion edge
follows one depth sample per pixel (pyrender resolves multisample depth by taking one sample, about
(0.375, 0.875) px into the pixel, not its centre), so masks there are up to half a pixel off.
The relative bias in the depth-mask path is exact (scene scaled about the camera centre, see
`render_occluded`); K follows COLMAP's pixel convention like the renderer.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from ..geometry import project, se3
from ..view.gl import ArrayRenderer, take_prepared
from ..view.offscreen import Renderer

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DepthBias:
    """Virtual wins the depth test where Z_virtual < Z_real + abs_m + rel * Z_real (world units)."""

    abs_m: float = 0.0
    rel: float = 0.005

    def threshold(self, real_depth: np.ndarray) -> np.ndarray:
        return real_depth + (self.abs_m + self.rel * real_depth)


Roi = tuple[int, int, int, int]  # x0, y0, x1, y1 (half-open), pixels


def visibility_mask(
    virtual_depth: np.ndarray, real_depth: np.ndarray | None, bias: DepthBias = DepthBias()
) -> np.ndarray:
    """Boolean (H, W): a virtual surface is there and (no real depth test, or it passes the test)."""
    vis = virtual_depth > 0
    if real_depth is None:
        return vis
    return vis & ((real_depth <= 0) | (virtual_depth < bias.threshold(real_depth)))


def composite_frame(
    frame_rgb: np.ndarray,
    virtual_rgb: np.ndarray,
    virtual_depth: np.ndarray,
    real_depth: np.ndarray | None,
    depth_bias: DepthBias = DepthBias(),
    virtual_alpha: np.ndarray | None = None,
    roi: Roi | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw virtual pixels nearer than the real scene into a copy of the frame.

    Parameters
    ----------
    frame_rgb : (H, W, 3) uint8, the camera frame.
    virtual_rgb : (h, w, 3) uint8, virtual colour; premultiplied by `virtual_alpha` when that is given.
    virtual_depth : (h, w) float, virtual depth along the optical axis, 0 = no virtual surface.
    real_depth : (h, w) or (H, W) float, the real scene's depth (0 = none); None = no occlusion handling.
    depth_bias : see `DepthBias`.
    virtual_alpha : (h, w) uint8 coverage, or None for opaque.
    roi : (x0, y0, x1, y1) where the (h, w) layers sit in the frame; None = the layers are full frame.

    Returns
    -------
    out_rgb : (H, W, 3) uint8, the composited frame.
    mask : (H, W) uint8, 255 where a virtual pixel is visible after occlusion, else 0.
    """
    H, W = frame_rgb.shape[:2]
    x0, y0, x1, y1 = roi if roi is not None else (0, 0, W, H)
    if virtual_depth.shape != (y1 - y0, x1 - x0):
        raise ValueError(f"virtual layer {virtual_depth.shape} does not match roi {(y1 - y0, x1 - x0)}")
    if real_depth is not None and real_depth.shape == (H, W) and (H, W) != virtual_depth.shape:
        real_depth = real_depth[y0:y1, x0:x1]
    vis = visibility_mask(virtual_depth, real_depth, depth_bias)
    out = frame_rgb.copy()
    mask = np.zeros((H, W), np.uint8)
    if not vis.any():
        return out, mask
    mask[y0:y1, x0:x1][vis] = 255
    region = out[y0:y1, x0:x1]
    v = virtual_rgb[vis].astype(np.uint16)
    if virtual_alpha is None:
        region[vis] = v
    else:
        inv = 255 - virtual_alpha[vis].astype(np.uint16)[:, None]
        f = region[vis].astype(np.uint16)
        region[vis] = np.minimum(v + (f * inv + 127) // 255, 255).astype(np.uint8)
    return out, mask


@dataclass
class Layers:
    """What `OcclusionRenderer.render` produced for one pose, all (h, w) arrays inside `roi`."""

    roi: Roi
    rgb: np.ndarray  # (h, w, 3) uint8 premultiplied virtual colour
    alpha: np.ndarray  # (h, w) uint8 coverage
    depth: np.ndarray  # (h, w) float32 virtual depth, 0 = none
    real_depth: np.ndarray | None  # (h, w) float32 scene depth, 0 = none; None without a scene mesh
    in_view: list[str]  # names of the virtual objects whose boxes reach the image
    render_s: float = 0.0


@dataclass
class Occluded:
    """One patch of `OcclusionRenderer.render_occluded`: the virtual layer after occlusion, inside `roi`."""

    roi: Roi
    rgb: np.ndarray  # (h, w, 3) uint8 premultiplied colour of the visible virtual surfaces
    alpha: np.ndarray  # (h, w) uint8 visible coverage (0 where hidden by the scene or empty)
    in_view: list[str]
    render_s: float = 0.0
    depth: np.ndarray | None = None  # (h, w) float32 depth of the nearest surface drawn, 0 = none


def blend_patches(
    frame_rgb: np.ndarray, patches: list[Occluded], mask_threshold: int = 128, half_lost: list | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """`blend_premultiplied` for disjoint patches: the composited frame and the full-frame mask. `half_lost`,
    a list, gets each patch's (ys, xs) int arrays of the pixels at exactly the threshold that the mask left
    out (`_mask_of`): they are still half covered, which the passes that recolour the frame need."""
    out = frame_rgb.copy()
    mask = np.zeros(frame_rgb.shape[:2], np.uint8)
    for p in patches:
        lost = _blend_into(out, mask, p.rgb, p.alpha, p.roi, mask_threshold)
        if half_lost is not None and lost is not None:
            half_lost.append(lost)
    return out, mask


def blend_premultiplied(
    frame_rgb: np.ndarray, rgb: np.ndarray, alpha: np.ndarray, roi: Roi, mask_threshold: int = 128
) -> tuple[np.ndarray, np.ndarray]:
    """Blend a premultiplied layer (h, w) placed at `roi` over the frame: ``rgb + (1 - a) * frame``.

    Returns the frame (H, W, 3) uint8 and the mask (H, W) uint8: 255 where the visible coverage is
    over `mask_threshold`/255 (half the pixel by default), 0 where under; a pixel exactly at it (2 of a
    4-sample pixel's samples) is 255 where its 3x3 neighbourhood's mean coverage is at least half (`_mask_of`).
    """
    out = frame_rgb.copy()
    mask = np.zeros(frame_rgb.shape[:2], np.uint8)
    _blend_into(out, mask, rgb, alpha, roi, mask_threshold)
    return out, mask


def _blend_into(
    out: np.ndarray, mask: np.ndarray, rgb: np.ndarray, alpha: np.ndarray, roi: Roi, mask_threshold: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """`blend_premultiplied` in place: `out` (H, W, 3) and `mask` (H, W) are written inside `roi`. Returns
    the frame's (ys, xs) int arrays of the pixels at exactly the threshold left out of the mask, or None."""
    import cv2

    x0, y0, x1, y1 = roi
    region = out[y0:y1, x0:x1]
    inv = cv2.merge([255 - alpha] * 3)  # (h, w, 3) uint8
    # rgb + round(frame * (255 - a) / 255), saturated: the same as the integer formula, faster than masking
    cv2.add(np.ascontiguousarray(rgb), cv2.multiply(region, inv, scale=1 / 255.0), dst=region)
    visible, tie = _mask_of(alpha, mask_threshold)
    mask[y0:y1, x0:x1][visible] = 255
    if tie is None:
        return None
    ys, xs = np.nonzero(tie & ~visible)
    return (ys + y0, xs + x0) if len(ys) else None


def _mask_of(alpha: np.ndarray, mask_threshold: int) -> tuple[np.ndarray, np.ndarray | None]:
    """The visible pixels (h, w) bool of a coverage (h, w) uint8, and those exactly at the threshold (or None
    when there are none). A pixel at exactly the threshold (half of it: 2 of 4 samples) does not say on
    which side of its centre the edge passes, and the truth splits such pixels about half and half; the 3x3
    neighbourhood's mean coverage does (a straight edge's side), so it decides them."""
    import cv2

    visible = alpha >= mask_threshold
    tie = alpha == mask_threshold
    if not tie.any():
        return visible, None
    mean = cv2.blur(alpha.astype(np.float32), (3, 3), borderType=cv2.BORDER_CONSTANT)
    visible &= ~tie | (mean >= mask_threshold - 0.5)
    return visible, tie


def split_mesh(mesh, max_faces: int = 20_000) -> list[tuple[object, np.ndarray]]:
    """Split a mesh (.vertices, .faces) into spatial chunks of about `max_faces` faces (a grid over face centroids).

    Returns (chunk `MeshArrays`, its bounding-box corners (8, 3)) pairs; the chunks' faces partition the
    mesh's faces, so rendering them all renders the mesh. Lets the renderer skip, per image region,
    the chunks that cannot appear there (a whole reconstruction costs a full pass on the software
    rasteriser even when it covers a few pixels).
    """
    from .ply_arrays import MeshArrays

    faces = np.asarray(mesh.faces)
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    n = max(1, int(np.ceil(len(faces) / max_faces)))
    cent = verts[faces].mean(axis=1)
    lo, hi = cent.min(0), cent.max(0)
    ext = np.maximum(hi - lo, 1e-12)
    big = ext > 1e-3 * ext.max()  # a flat mesh is split in its plane only
    side = (np.prod(ext[big]) / n) ** (1.0 / big.sum())  # cubic-ish cells, about n of them
    g = np.where(big, np.maximum(1, np.round(ext / side)), 1).astype(int)
    cell = np.minimum(((cent - lo) / ext * g).astype(int), g - 1)
    key = (cell[:, 0] * g[1] + cell[:, 1]) * g[2] + cell[:, 2]
    out = []
    for k in np.flatnonzero(np.bincount(key)):  # np.unique's values (key >= 0) without its numpy.ma import
        f = faces[key == k]
        used, inv = np.unique(f, return_inverse=True)
        chunk = MeshArrays(verts[used], inv.reshape(-1, 3))
        a, b = verts[used].min(0), verts[used].max(0)
        corners = np.array([[x, y, z] for x in (a[0], b[0]) for y in (a[1], b[1]) for z in (a[2], b[2])])
        out.append((chunk, corners))
    return out


def _diagonal(points: np.ndarray) -> float:
    """Length of the bounding-box diagonal of (N, 3) points (1.0 for a single point)."""
    return float(np.linalg.norm(points.max(0) - points.min(0))) or 1.0


class OcclusionRenderer:
    """Renders virtual objects (colour) and the scene mesh (depth only) for a pose, inside the objects' ROI.

    Uses one `Renderer` for its lifetime. The ROI is the bounding rectangle of the projected
    convex-hull vertices of the objects, plus `margin` pixels, grown to a multiple of `quantum` pixels
    (so the offscreen framebuffer is not reallocated every frame). Rendering a crop is exact: the
    principal point is shifted by the crop's integer offset, so the pixel grid is unchanged.
    """

    def __init__(
        self,
        K: np.ndarray,
        width: int,
        height: int,
        objects: list,
        scene_mesh=None,
        renderer=None,
        margin: int = 2,
        quantum: int = 32,
        lambert: tuple[float, float] = (0.45, 0.55),
        chunk_faces: int = 20_000,
    ):

        self.K = np.asarray(K, dtype=np.float64)
        self.width, self.height = int(width), int(height)
        self.objects = list(objects)
        self.margin, self.quantum, self.lambert = margin, quantum, lambert
        self.cluster_waste = 1.5
        self.chunk_faces = chunk_faces
        arrays = all(getattr(o, "primitives", None) is not None for o in self.objects)
        if renderer is None:  # plain arrays drawn without pyrender; an object read by trimesh needs it
            if arrays:
                renderer = take_prepared() or ArrayRenderer(self.width, self.height)
            else:
                renderer = Renderer(self.width, self.height)
            self._own_renderer = True
        else:
            self._own_renderer = False
        self.renderer = renderer
        self.names = [f"virtual:{i}:{o.name}" for i, o in enumerate(self.objects)]
        for name, o in zip(self.names, self.objects):
            if arrays and isinstance(self.renderer, ArrayRenderer):
                self.renderer.add_primitives(name, o.primitives, pose=o.world_from_object)
            else:
                self.renderer.add_mesh(name, o.scene, pose=o.world_from_object)
        self.has_scene = scene_mesh is not None
        self.scene_chunks: list[tuple[str, np.ndarray]] = []  # (node name, box corners (8, 3) world)
        if self.has_scene:  # depth only, never colour (also serves the depth-only pass of `render`)
            for k, (chunk, box) in enumerate(split_mesh(scene_mesh, self.chunk_faces)):
                self.renderer.add_depth_mask(f"scene:{k}", chunk)
                self.scene_chunks.append((f"scene:{k}", box))
        corners = [o.hull_world() for o in self.objects]
        scene_pts = [np.asarray(scene_mesh.bounds)] if self.has_scene else []
        diag = _diagonal(np.concatenate(corners + scene_pts))
        # near/far from the geometry's size (a reconstruction's units are arbitrary): 24-bit depth keeps
        # ~1e-4 relative precision at 100 x znear, far below the depth bias. The near plane follows the
        # real scene, which must stay drawn in front of the objects: a huge object (scaled by 1e12) must
        # not push it beyond the real wall, which would then be clipped and the object drawn over it.
        near_ref = min(diag, _diagonal(scene_pts[0])) if self.has_scene else diag
        self.znear, self.zfar = 1e-4 * near_ref, 1e3 * diag
        self._corners = corners
        self.latest: tuple[np.ndarray, list[Occluded]] | None = None
        """The pose (4, 4) and patches of the latest `render_occluded`."""

    @property
    def object_hulls(self) -> list[np.ndarray]:
        """Per object: its convex hull's vertices (M, 3), world frame."""
        return self._corners

    def object_rects(self, cam_from_world: np.ndarray) -> list[Roi | None]:
        """Per object: its convex hull's image rectangle (clipped), None when it cannot reach the image."""
        out = []
        for c in self._corners:
            uv, z = project(self.K, cam_from_world, c)
            if np.all(z <= self.znear):
                out.append(None)
                continue
            if np.any(z <= self.znear):  # the hull straddles the camera plane: it may cover anything
                out.append((0, 0, self.width, self.height))
                continue
            x0, y0 = np.floor(uv.min(0)).astype(int) - self.margin
            x1, y1 = np.ceil(uv.max(0)).astype(int) + 1 + self.margin
            x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, self.width), min(y1, self.height)
            out.append((x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None)
        return out

    def _grow(self, x0: int, y0: int, x1: int, y1: int) -> Roi:
        """A rectangle grown to a multiple of `quantum` pixels, kept inside the image."""
        q = self.quantum
        w = min(self.width, -(-(x1 - x0) // q) * q)
        h = min(self.height, -(-(y1 - y0) // q) * q)
        x0, y0 = min(x0, self.width - w), min(y0, self.height - h)
        return x0, y0, x0 + w, y0 + h

    def roi(self, rects: list[Roi | None]) -> Roi | None:
        """Union of the object rectangles, grown to a multiple of `quantum` inside the image."""
        rects = [r for r in rects if r is not None]
        if not rects:
            return None
        return self._grow(
            min(r[0] for r in rects), min(r[1] for r in rects), max(r[2] for r in rects), max(r[3] for r in rects)
        )

    def clusters(self, rects: list[Roi | None]) -> list[Roi]:
        """Disjoint grown rectangles covering the object rectangles, one per group of nearby objects.

        Two groups are merged when their grown rectangles overlap or when their union is at most
        `cluster_waste` times their summed areas: rendering costs per pixel, and each render call too.
        """
        waste = self.cluster_waste
        groups = [r for r in rects if r is not None]
        area = lambda r: (r[2] - r[0]) * (r[3] - r[1])
        union = lambda a, b: (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
        overlap = lambda a, b: a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]
        merged = True
        while merged and len(groups) > 1:
            merged = False
            for i in range(len(groups)):
                for j in range(i + 1, len(groups)):
                    a, b = groups[i], groups[j]
                    if overlap(self._grow(*a), self._grow(*b)) or area(union(a, b)) <= waste * (area(a) + area(b)):
                        groups[i] = union(a, b)
                        del groups[j]
                        merged = True
                        break
                if merged:
                    break
        return [self._grow(*g) for g in groups]

    def _set_scene_pose(self, world_from_mesh: np.ndarray) -> None:
        for name, _ in self.scene_chunks:
            self.renderer.set_pose(name, world_from_mesh)

    def _chunks_in(self, roi: Roi, cam_from_world: np.ndarray) -> list[str]:
        """Names of the scene chunks whose boxes can reach the image rectangle `roi` (CPU frustum culling)."""
        x0, y0, x1, y1 = roi
        out = []
        for name, corners in self.scene_chunks:
            uv, z = project(self.K, cam_from_world, corners)
            if np.all(z <= self.znear):
                continue
            if np.any(z <= self.znear):  # straddles the camera plane: keep
                out.append(name)
                continue
            lo, hi = uv.min(0), uv.max(0)
            if lo[0] < x1 and hi[0] > x0 and lo[1] < y1 and hi[1] > y0:
                out.append(name)
        return out

    def _crop_K(self, roi: Roi) -> tuple[np.ndarray, int, int]:
        """K of a crop (principal point shifted by its integer offset), its width and height."""
        x0, y0, x1, y1 = roi
        K = self.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        return K, x1 - x0, y1 - y0

    def render(self, cam_from_world: np.ndarray, occlusion: bool = True) -> Layers | None:
        """Virtual colour/coverage/depth and scene depth inside the ROI; None when no object is in view."""
        t0 = time.perf_counter()
        crop = self._crop(cam_from_world)
        if crop is None:
            return None
        roi, rects, K, w, h = crop
        if self.has_scene:
            self._set_scene_pose(np.eye(4))
        rgba, depth = self.renderer.render_rgba(
            K, cam_from_world, w, h, only=self.names, lambert=self.lambert, znear=self.znear, zfar=self.zfar
        )
        real = None
        if occlusion and self.has_scene and np.any(depth > 0):
            real = self.renderer.render_depth(
                K, cam_from_world, w, h, only=self._chunks_in(roi, cam_from_world), znear=self.znear, zfar=self.zfar
            )
        elif occlusion and self.has_scene:
            real = np.zeros_like(depth)
        in_view = [o.name for o, r in zip(self.objects, rects) if r is not None]
        return Layers(roi, rgba[..., :3], rgba[..., 3], depth, real, in_view, time.perf_counter() - t0)

    def _crop(self, cam_from_world: np.ndarray):
        """ROI, per-object rectangles, K of the crop, crop width and height; None when nothing is in view."""
        rects = self.object_rects(cam_from_world)
        roi = self.roi(rects)
        if roi is None:
            return None
        return (roi, rects, *self._crop_K(roi))

    def render_occluded(
        self, cam_from_world: np.ndarray, rel_bias: float = DepthBias().rel, occlusion: bool = True, depth: bool = True
    ) -> list[Occluded]:
        """Virtual colour after occlusion, the GPU depth test doing the occlusion; [] when nothing is in view.

        One `Occluded` patch per cluster of nearby objects (`clusters`; patches are disjoint), each
        rendering every object and the scene inside its rectangle in one pass: the virtual objects lit
        (occlusar's cheap shader, see `Renderer.render_rgba`) and the scene mesh as a depth mask. The
        multisample resolve then gives each pixel the colour of its visible virtual samples,
        premultiplied, and their coverage, so occlusion edges come out anti-aliased and the mask is
        "visible coverage >= 1/2". The relative depth bias is exact: the scene mesh is scaled by
        (1 + rel_bias) about the camera centre, which multiplies every scene depth by (1 + rel_bias) and
        leaves its image unchanged. `occlusion=False` skips the scene; `depth=False` leaves the patches'
        depth None (neither resolved nor read back).
        """
        t0 = time.perf_counter()
        rects = self.object_rects(cam_from_world)
        in_view = [o.name for o, rc in zip(self.objects, rects) if rc is not None]
        r, kw = self.renderer, dict(znear=self.znear, zfar=self.zfar, lambert=self.lambert)
        with_scene = self.has_scene and occlusion
        if with_scene:
            C = -cam_from_world[:3, :3].T @ cam_from_world[:3, 3]
            self._set_scene_pose(se3(np.eye(3) * (1.0 + rel_bias), -rel_bias * C))
        out = []
        for roi in self.clusters(rects):
            K, w, h = self._crop_K(roi)
            only = self.names + (self._chunks_in(roi, cam_from_world) if with_scene else [])
            rgba, z = r.render_rgba(K, cam_from_world, w, h, only=only, depth=depth, **kw)
            out.append(Occluded(roi, rgba[..., :3], rgba[..., 3], in_view, depth=z))
        if out:
            out[0].render_s = time.perf_counter() - t0
        # a pass after the blend reads the objects' depth here (where alpha > 0) instead of drawing it again
        self.latest = (np.array(cam_from_world, float), out)
        return out

    def render_occluded_and_plain(
        self, cam_from_world: np.ndarray, rel_bias: float = DepthBias().rel, depth: bool = True
    ) -> tuple[list[Occluded], list[Occluded]]:
        """`render_occluded(..., depth=False)` and `render_occluded(..., occlusion=False, depth=depth)` of one
        pose, as (occluded, plain) patch lists of the same rectangles: where the renderer can, each rectangle's
        objects are drawn once and the scene mask over them (`ArrayRenderer.render_rgba_then`), the same
        samples as the two renders from scratch. `latest` is the plain patches, as after those two."""
        then = getattr(self.renderer, "render_rgba_then", None)
        if then is None or not self.has_scene:
            occluded = self.render_occluded(cam_from_world, rel_bias, depth=False)
            if not occluded:
                return occluded, []
            return occluded, self.render_occluded(cam_from_world, rel_bias, occlusion=False, depth=depth)
        t0 = time.perf_counter()
        rects = self.object_rects(cam_from_world)
        in_view = [o.name for o, rc in zip(self.objects, rects) if rc is not None]
        kw = dict(znear=self.znear, zfar=self.zfar, lambert=self.lambert)
        C = -cam_from_world[:3, :3].T @ cam_from_world[:3, 3]
        self._set_scene_pose(se3(np.eye(3) * (1.0 + rel_bias), -rel_bias * C))
        occluded, plain = [], []
        for roi in self.clusters(rects):
            K, w, h = self._crop_K(roi)
            chunks = self._chunks_in(roi, cam_from_world)
            rgba, z, over = then(K, cam_from_world, w, h, self.names, chunks, depth=depth, **kw)
            occluded.append(Occluded(roi, over[..., :3], over[..., 3], in_view))
            plain.append(Occluded(roi, rgba[..., :3], rgba[..., 3], in_view, depth=z))
        if occluded:
            occluded[0].render_s = plain[0].render_s = time.perf_counter() - t0
        self.latest = (np.array(cam_from_world, float), plain)
        return occluded, plain

    def close(self) -> None:
        for name in self.names:
            self.renderer.remove_mesh(name)
        for name, _ in self.scene_chunks:
            self.renderer.remove_mesh(name)
        if self._own_renderer:
            self.renderer.close()
