"""One frame's moving-occluder pass: plate, comparison, contact depth, and the virtual pixels hidden.

Per cluster of virtual objects, a detection region (their rectangle plus a margin, and more below, where the
feet of whatever stands in front of them are) is compared with the background plate; what is not the scene
is matted (edges snapped to the frame's edges with a colour-guided filter) and given a depth by the contact
rule (`moving.depth`); where it is nearer than the virtual surface the composite shows the frame instead
(`apply_hide`: exactly the blend of the virtual layer with its coverage reduced by the matte).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from ..render.composite import Occluded
from .depth import blob_depths
from .detect import DetectConfig, MoverDetector
from .plate import PlateRenderer, Rect


@dataclass(frozen=True)
class MovingConfig:
    """Where the pass looks and at which scale it compares."""

    margin_px: int = 16
    """Detection region: the objects' rectangle grown by this many pixels..."""
    margin_frac: float = 0.25
    """...or this share of its size, whichever is larger, on every side..."""
    below_frac: float = 1.0
    """...and by this share of its height below it (in the image), where a thing in front stands."""
    scale: int = 2
    """The comparison runs on every `scale`-th pixel (blobs are large); the matte comes back at full size."""
    plate_scale: int = 2
    """The plate is drawn on every `plate_scale`-th pixel and resized to the working scale: the software
    rasteriser's cost follows the pixels drawn (4x multisampled), and a vertex-coloured plate is smooth."""
    plate_multisample: bool = False
    """The (culled, vertex-coloured) plate drawn with one sample at each pixel's centre, not 4x multisampled:
    the comparison forgives a pixel or two of misregistration (`DetectConfig.tolerance_px`), and the software
    rasteriser's multisample buffer costs about as much as the plate's triangles (its resolve and samples:
    half the plate's render time in a composite)."""
    plate_chunk_faces: int = 100_000
    """The plate mesh is drawn in spatial chunks of about this many faces, those that can reach a region: the
    composite's plate (its occluder, 60k faces) in one, as pyrender's cost per primitive drawn (its Python
    per draw call) exceeds what culling saves the rasteriser."""
    merge_waste: float = 1.0
    """Regions are drawn as one when their union is at most this many times their summed areas: the plate's
    render costs per triangle drawn much more than per pixel."""
    snap_radius_720: float = 12.0
    """Guided-filter radius (pixels of a 720-line frame) snapping the matte's edges to the frame's: wide
    enough that a window at a mask standing a few pixels proud of a thing holds more of the scene beside it
    than of the band (6 at 360 lines)."""
    snap_eps: float = 1e-3
    min_interior_frac: float = 0.005
    """A blob inside its region (not entering it) must cover this share of the frame (`DetectConfig`)."""
    split_jump: float = 0.15
    """A blob without a visible contact is looked at again as runs of image columns whose lowest pixel
    steps by more than this share of its height between them (`moving.depth.blob_depths`): two things
    side by side, a near one cut by the frame's bottom and one standing on the floor, found as one blob."""
    shrink_px: int = 1
    """Full-size pixels the mask of what was found is eroded by before its edges are snapped: the comparison's
    blur and pooling at the working scale carry a thing's colour about a working pixel out over the scene
    beside it, so the mask stands that much proud of the thing's outline (0: as found); only near strong
    evidence (`shrink_found`)."""
    shrink_keep: float = 0.5
    """A pixel the shrink would take stays where its colour in the frame is nearer the thing's own (the mean of
    the mask's pixels a few pixels inside, nearby) than this share of its distance to the scene's beside it (the
    mean of the pixels a few pixels outside): the thing's own edge shows the thing, a pixel its colour was
    carried over shows the scene (`shrink_found`; 0: the shrink takes every pixel near strong evidence)."""
    detect: DetectConfig = field(default_factory=DetectConfig)


def _disc(radius: int) -> np.ndarray:
    """(2r+1, 2r+1) uint8 elliptic structuring element."""
    import cv2

    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1,) * 2)


def shrink_found(
    mask: np.ndarray,
    strong: np.ndarray,
    px: int,
    frame: np.ndarray | None = None,
    keep: float = 0.0,
    radius: int = 4,
    gap: int = 3,
) -> np.ndarray:
    """(h, w) bool: the found `mask` (full size) eroded by a disc of `px`, but only within two working pixels
    of the detector's strong evidence `strong` (working scale, resized to the mask's shape).

    The comparison's blur and pooling carry a thing's colour out over the scene beside it only where it
    differs strongly from the plate; where the mask's edge is held by weak evidence alone (the thing's
    colour close to the scene's), nothing was carried out, the mask stands at or inside the outline, and
    eroding it draws the object over the thing's edge.

    frame: (h, w, 3) the region's full-size pixels, with `keep` > 0: a pixel the erosion would take stays
    where its colour's distance to the thing's (the mean of the mask's pixels `gap` or more inside it within
    `radius`) is less than `keep` times its distance to the scene's (the mean of the pixels `gap` or more
    outside). A pixel the blur carried the thing's colour over shows the scene at full size; where the mask
    already stands at the outline (a thing whose colour is close to the scene's only along its edge, the
    strong evidence inside), the pixel is the thing's own and the erosion drew the object over it.
    """
    import cv2

    near = cv2.dilate(strong.astype(np.uint8), np.ones((5, 5), np.uint8))
    if near.shape != mask.shape:
        near = cv2.resize(near, mask.shape[::-1], interpolation=cv2.INTER_NEAREST)
    out = (cv2.erode(mask.astype(np.uint8), _disc(px)) > 0) | (mask & (near == 0))
    if frame is None or keep <= 0:
        return out
    ys, xs = np.nonzero(mask & ~out)
    if len(ys) == 0:
        return out
    # the two means at those pixels only, from integral images of the rectangle around them (their windows and
    # the reach of the inner and outer masks)
    h, w = mask.shape
    e = radius + gap + 1
    y0, y1, x0, x1 = max(ys.min() - e, 0), min(ys.max() + e + 1, h), max(xs.min() - e, 0), min(xs.max() + e + 1, w)
    m8 = mask[y0:y1, x0:x1].astype(np.uint8)
    img = np.ascontiguousarray(frame[y0:y1, x0:x1])
    ly, lx = ys - y0, xs - x0
    r0, r1 = np.maximum(ly - radius, 0), np.minimum(ly + radius + 1, y1 - y0)
    c0, c1 = np.maximum(lx - radius, 0), np.minimum(lx + radius + 1, x1 - x0)
    f = img[ly, lx].astype(np.float64)
    dist, seen = [], []
    for sel in (cv2.erode(m8, _disc(gap)), 1 - cv2.dilate(m8, _disc(gap))):  # inside, outside: 0 / 1
        n_ii = cv2.integral(sel)
        c_ii = cv2.integral(cv2.bitwise_and(img, img, mask=sel))
        n = n_ii[r1, c1] - n_ii[r0, c1] - n_ii[r1, c0] + n_ii[r0, c0]
        c = (c_ii[r1, c1] - c_ii[r0, c1] - c_ii[r1, c0] + c_ii[r0, c0]).astype(np.float64)
        dist.append(((f - c / np.maximum(n, 1)[:, None]) ** 2).sum(-1))
        seen.append(n > 0)
    stay = seen[0] & seen[1] & (dist[0] < keep * keep * dist[1])
    out[ys[stay], xs[stay]] = True
    return out


def _merge(rects: list[Rect], waste: float = 1.0) -> list[Rect]:
    """Rectangles merged into their unions until none overlap and no union of two is at most `waste` times
    their summed areas."""

    def area(r):
        return (r[2] - r[0]) * (r[3] - r[1])

    rects = list(rects)
    merged = True
    while merged:
        merged = False
        for i in range(len(rects)):
            for j in range(i + 1, len(rects)):
                a, b = rects[i], rects[j]
                u = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
                overlap = a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]
                if overlap or area(u) <= waste * (area(a) + area(b)):
                    rects[i] = u
                    del rects[j]
                    merged = True
                    break
            if merged:
                break
    return rects


def detection_regions(rects: list[Rect | None], width: int, height: int, cfg: MovingConfig) -> list[Rect]:
    """Detection regions (merged, clipped to width x height) around the objects' image rectangles."""
    out = []
    for r in rects:
        if r is None:
            continue
        x0, y0, x1, y1 = r
        m = max(cfg.margin_px, int(cfg.margin_frac * max(x1 - x0, y1 - y0)))
        below = int(cfg.below_frac * (y1 - y0))
        out.append((max(x0 - m, 0), max(y0 - m, 0), min(x1 + m, width), min(y1 + m + below, height)))
    q = max(1, cfg.scale)  # corners on the working scale's grid
    out = [(x0 // q * q, y0 // q * q, x1 // q * q, y1 // q * q) for x0, y0, x1, y1 in _merge(out, cfg.merge_waste)]
    return [r for r in out if r[2] - r[0] >= 4 * q and r[3] - r[1] >= 4 * q]


def colour_guided_filter(guide: np.ndarray, src: np.ndarray, radius: int, eps: float) -> np.ndarray:
    """Colour-guided filter (He et al. 2013) of `src` (h, w) float32 with `guide` (h, w, 3) float32 in 0..1,
    the per-window 3x3 systems solved in closed form (a batched LAPACK solve costs ten times more).

    Per window, src ~ a . guide + b (least squares, ridge `eps`); returns (h, w) float32, the windows'
    models averaged.
    """
    import cv2

    def box(x):
        return cv2.boxFilter(x, -1, (2 * radius + 1, 2 * radius + 1), borderType=cv2.BORDER_REFLECT)

    g, p = np.ascontiguousarray(guide, np.float32), np.ascontiguousarray(src, np.float32)
    # the guide's channels as contiguous planes, and the products written into their own temporaries: the
    # same float32 operations in the same order as on the (h, w, 3) array, with fewer strided passes and copies
    gc = cv2.split(g)
    mg = [box(x) for x in gc]
    mp = box(p)
    cov = [box(x * p) - m * mp for x, m in zip(gc, mg)]

    def minus(a, b, c, d):  # a * b - c * d
        out = a * b
        out -= c * d
        return out

    v = {}
    for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)):
        v[i, j] = box(gc[i] * gc[j])
        v[i, j] -= mg[i] * mg[j]
        if i == j:
            v[i, j] += np.float32(eps)
    a11, a12, a13, a22, a23, a33 = v[0, 0], v[0, 1], v[0, 2], v[1, 1], v[1, 2], v[2, 2]
    # the inverse of the symmetric matrix by its cofactors
    c11, c12, c13 = minus(a22, a33, a23, a23), minus(a13, a23, a12, a33), minus(a12, a23, a13, a22)
    c22, c23, c33 = minus(a11, a33, a13, a13), minus(a12, a13, a11, a23), minus(a11, a22, a12, a12)
    det = a11 * c11
    det += a12 * c12
    det += a13 * c13
    det[~(np.abs(det) > 1e-12)] = np.float32(1e-12)

    def solve(x, y, z):  # (x b0 + y b1 + z b2) / det
        out = x * cov[0]
        out += y * cov[1]
        out += z * cov[2]
        out /= det
        return out

    a0, a1, a2 = solve(c11, c12, c13), solve(c12, c22, c23), solve(c13, c23, c33)
    b = a0 * mg[0]
    b += a1 * mg[1]
    b += a2 * mg[2]
    b = mp - b
    out = box(a0) * gc[0]
    out += box(a1) * gc[1]
    out += box(a2) * gc[2]
    out += box(b)
    return out


@dataclass
class FrameMoving:
    """What the pass found in one frame: the matte (H, W) uint8 of the things found (255 = all thing), `hide`
    (H, W) float32 in [0, 1] (the share of each pixel that is a thing nearer than the virtual surface), the
    foreground and detection-region pixel counts, the pass's seconds, and `hide_box`: a rectangle (x0, y0,
    x1, y1) outside which `hide` is 0 (the regions it was written in; None: 0 everywhere)."""

    matte: np.ndarray
    hide: np.ndarray
    foreground_px: int = 0
    region_px: int = 0
    seconds: float = 0.0
    hide_box: Rect | None = None


@dataclass
class FramePlates:
    """One frame's GL work (`MovingOccluders.render_plates`): the pose (4, 4), the detection regions
    (full-size pixels), per region its raw plate render (colour (h, w, 3) uint8, depth (h, w) float32,
    0 = no scene), and the composite's render of the objects at this pose (`OcclusionRenderer.latest`, or
    None); without it and without a lens, `virtual`: the objects' depth (h, w) float32 in each region's frame
    rectangle, drawn."""

    cam_from_world: np.ndarray
    regions: list[Rect]
    raw: list[tuple[np.ndarray, np.ndarray]]
    latest: object = None
    virtual: list[np.ndarray] | None = None


def apply_hide(
    out: np.ndarray, frame: np.ndarray, mask: np.ndarray | None, hide: np.ndarray, box: Rect | None = None
) -> tuple[int, np.ndarray]:
    """Show the frame where a nearer thing hides the virtual objects; returns (virtual pixels hidden, mask).

    out: (H, W, 3) uint8 composited frame, changed in place to (1 - hide) * out + hide * frame: the same as
    blending the virtual layer with its coverage times (1 - hide); frame: (H, W, 3) uint8 the frame under
    it; mask: (H, W) uint8 visibility mask (255 = visible virtual pixel) or None; hide: (H, W) float32;
    box: (x0, y0, x1, y1) outside which `hide` is 0 (`FrameMoving.hide_box`; None: anywhere), so that only
    it is searched. The mask's pixels hidden by half or more are cleared (a new array; `mask` is not changed).
    """
    bx0, by0, bx1, by1 = box if box is not None else (0, 0, hide.shape[1], hide.shape[0])
    ys, xs = np.nonzero(hide[by0:by1, bx0:bx1] > 0)
    if len(ys) == 0:
        return 0, mask
    y0, y1, x0, x1 = by0 + ys.min(), by0 + ys.max() + 1, bx0 + xs.min(), bx0 + xs.max() + 1
    h = hide[y0:y1, x0:x1, None]
    o = out[y0:y1, x0:x1].astype(np.float32)
    out[y0:y1, x0:x1] = np.rint(o * (1.0 - h) + frame[y0:y1, x0:x1].astype(np.float32) * h).astype(np.uint8)
    if mask is None:
        return 0, mask
    gone = (mask[y0:y1, x0:x1] > 0) & (hide[y0:y1, x0:x1] >= 0.5)
    new = mask.copy()
    new[y0:y1, x0:x1][gone] = 0
    return int(gone.sum()), new


class MovingOccluders:
    """The pass along one video (state: last frame's foreground, the photometric gains).

    renderer: the compositor's offscreen Renderer; mesh: the scene mesh with appearance (world frame);
    occ: the compositor's `OcclusionRenderer` (its pinhole camera, object rectangles and virtual meshes);
    frame_size: (W, H) of the video; warp: its `render.distortion.LensWarp` or None; up: (3,) the scene's
    up, world frame.
    """

    def __init__(
        self,
        renderer,
        mesh,
        occ,
        frame_size: tuple[int, int],
        warp=None,
        up=(0.0, 0.0, 1.0),
        cfg: MovingConfig = MovingConfig(),
    ):
        self.renderer, self.occ, self.warp, self.cfg = renderer, occ, warp, cfg
        self.width, self.height = int(frame_size[0]), int(frame_size[1])
        self.up = np.asarray(up, float)
        self.plate = PlateRenderer(
            renderer,
            mesh,
            occ.K,
            occ.width,
            occ.height,
            occ.znear,
            occ.zfar,
            chunk_faces=cfg.plate_chunk_faces,
            multisample=cfg.plate_multisample,
        )
        interior = int(cfg.min_interior_frac * self.width * self.height / max(cfg.scale, 1) ** 2)
        self.detector = MoverDetector(dataclasses.replace(cfg.detect, min_interior_px=interior))
        self.previous = np.zeros((self.height, self.width), bool)
        self.previous_pose: np.ndarray | None = None
        self.previous_rgb: np.ndarray | None = None

    def _plate_grid(self, rect: Rect) -> tuple[Rect, np.ndarray]:
        """A region's rectangle on the plate's pixel grid (pinhole, no lens) and the plate's camera K (3, 3):
        self.occ.K scaled by 1 / `plate_scale`, its principal point moved so that the region's corner lies
        on the plate's grid exactly."""
        ps = max(self.cfg.plate_scale, self.cfg.scale)
        x0, y0, x1, y1 = rect
        K = self.occ.K.copy()
        K[:2] /= ps
        pw, ph = -(-(x1 - x0) // ps), -(-(y1 - y0) // ps)
        px0, py0 = x0 / ps, y0 / ps
        K[0, 2] -= px0 - int(px0)
        K[1, 2] -= py0 - int(py0)
        return (int(px0), int(py0), int(px0) + pw, int(py0) + ph), K

    def render_plates(self, cam_from_world: np.ndarray, latest=None) -> FramePlates:
        """The frame's GL work: the detection regions and their background plates drawn at this pose (raw
        renders: the plate's scale without a lens, the pinhole canvas with one), and the composite's own
        render of the objects at this pose kept for `find` (`latest`: `OcclusionRenderer.latest` of this
        frame's renders, default the renderer's own). Without a lens and without such a render (or one
        without depth), the objects' depth in every region is drawn here, so that `find` draws nothing."""
        cam_from_world = np.asarray(cam_from_world, float)
        s = self.cfg.scale
        regions = detection_regions(self.occ.object_rects(cam_from_world), self.occ.width, self.occ.height, self.cfg)
        ps = max(self.cfg.plate_scale, s)  # the plate's pixel grid rounds a region out by up to a pixel of it
        self.plate.prepare(cam_from_world, [(x0 - ps, y0 - ps, x1 + ps, y1 + ps) for x0, y0, x1, y1 in regions])
        if self.warp is not None:  # the pinhole canvas, warped by `_plate`
            raw = [self.plate.render(cam_from_world, rect) for rect in regions]
        else:
            # one render per region, not one of their union: the software rasteriser's cost follows the
            # triangles inside the viewport, and those between two regions are many (measured: dearer)
            raw = [self.plate.render(cam_from_world, *self._plate_grid(rect)) for rect in regions]
        latest = latest if latest is not None else getattr(self.occ, "latest", None)
        if latest is not None and (
            not np.array_equal(latest[0], cam_from_world) or any(p.depth is None for p in latest[1])
        ):
            latest = None
        virtual = None
        if self.warp is None and latest is None:
            virtual = [self._virtual_depth(r, self._frame_rect(r), cam_from_world, None) for r in regions]
        return FramePlates(cam_from_world, regions, raw, latest, virtual)

    def _frame_rect(self, rect: Rect) -> Rect:
        """A region's frame rectangle without a lens: its sides cut to multiples of the working scale."""
        s = self.cfg.scale
        x0, y0, x1, y1 = rect
        return (x0, y0, x0 + (x1 - x0) // s * s, y0 + (y1 - y0) // s * s)

    def _plate(self, rect: Rect, raw: tuple[np.ndarray, np.ndarray], rgb: np.ndarray):
        """A region's frame crop and plate at the working scale from its raw render, or None when it leaves
        the frame (CPU only).

        Returns (frame rect (full-size pixels, sides multiples of `scale`), frame crop (full size), then at
        the working scale: frame, plate colour, plate depth, pinhole uv (h, w, 2) of the pixels' centres in
        full-size pinhole pixels).
        """
        import cv2

        s = self.cfg.scale
        plate, depth = raw
        if self.warp is None:  # no lens: the plate is drawn at the plate's scale, resized to the working one
            x0, y0, x1, y1 = rect
            w, h = (x1 - x0) // s, (y1 - y0) // s
            ps = max(self.cfg.plate_scale, s)
            if ps != s:
                # plate pixel (i + 0.5) * ps covers working pixels (i + 0.5) * ps / s: resize by the ratio
                f = s / ps
                M = np.array([[f, 0, 0.5 * f - 0.5], [0, f, 0.5 * f - 0.5]], np.float32)
                flags = cv2.WARP_INVERSE_MAP
                plate = cv2.warpAffine(
                    plate, M, (w, h), flags=cv2.INTER_LINEAR | flags, borderMode=cv2.BORDER_REPLICATE
                )
                depth = cv2.warpAffine(
                    depth, M, (w, h), flags=cv2.INTER_NEAREST | flags, borderMode=cv2.BORDER_REPLICATE
                )
            else:
                plate, depth = plate[:h, :w], depth[:h, :w]
            fr = self._frame_rect(rect)
            uv = np.empty((h, w, 2))  # the meshgrid of the centres, written in place
            uv[..., 0] = x0 + (np.arange(w) + 0.5) * s
            uv[..., 1] = (y0 + (np.arange(h) + 0.5) * s)[:, None]
        else:
            q = self.warp.warp(Occluded(rect, plate, ((depth > 0) * 255).astype(np.uint8), []))
            if q is None:
                return None
            fx0, fy0, fx1, fy1 = q.roi
            w, h = (fx1 - fx0) // s, (fy1 - fy0) // s
            if w < 4 or h < 4:
                return None
            fr = (fx0, fy0, fx0 + w * s, fy0 + h * s)
            m = self.warp.map[fy0 : fy0 + h * s, fx0 : fx0 + w * s]
            d = cv2.remap(
                depth,
                m[..., 0] - np.float32(rect[0]),
                m[..., 1] - np.float32(rect[1]),
                cv2.INTER_NEAREST,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0,
            )
            d[q.alpha[: h * s, : w * s] < 255] = 0  # a plate pixel mixing scene and nothing is no clean background
            plate = cv2.resize(q.rgb[: h * s, : w * s], (w, h), interpolation=cv2.INTER_AREA)
            depth = d[s // 2 :: s, s // 2 :: s][:h, :w]
            # canvas pixel coordinates (OpenCV) of the frame pixels -> the pinhole's COLMAP convention
            uv = m[s // 2 :: s, s // 2 :: s][:h, :w].astype(np.float64) + 0.5
            uv += self.warp.offset  # the canvas is the pinhole image shifted by `offset`
        x0, y0, x1, y1 = fr
        crop = rgb[y0:y1, x0:x1]
        small = cv2.resize(crop, (w, h), interpolation=cv2.INTER_AREA) if s > 1 else crop
        return fr, crop, small, plate, depth, uv

    def _virtual_depth(self, rect: Rect, frame_rect: Rect, cam_from_world: np.ndarray, latest) -> np.ndarray:
        """Depth (h, w) float32 of the virtual objects in the frame rectangle (0 = none): where they are drawn
        (the only place a thing can hide them), from the composite's own render of this pose (`latest`,
        `render_plates`) when there is one, else drawn here (GL: with lens distortion only)."""
        import cv2

        drawn = self._drawn_depth(frame_rect, latest)
        if drawn is not None:
            return drawn
        K = self.occ.K.copy()
        kw = dict(only=self.occ.names, znear=self.occ.znear, zfar=self.occ.zfar)
        if self.warp is None:  # drawn at the working scale (frame_rect's corners lie on its grid)
            s = self.cfg.scale
            x0, y0, x1, y1 = frame_rect
            K[:2] /= s
            K[0, 2] -= x0 // s
            K[1, 2] -= y0 // s
            z = self.renderer.render_depth(K, cam_from_world, (x1 - x0) // s, (y1 - y0) // s, **kw)
            if s > 1:
                # grown by a working pixel (the farther depth wins), so that no full-size pixel of an object's
                # outline falls outside the coarser silhouette; outside an object a depth does no harm
                z = cv2.resize(
                    cv2.dilate(z, np.ones((3, 3), np.uint8)), (x1 - x0, y1 - y0), interpolation=cv2.INTER_NEAREST
                )
            return z
        x0, y0, x1, y1 = rect
        K[0, 2] -= x0
        K[1, 2] -= y0
        z = self.renderer.render_depth(K, cam_from_world, x1 - x0, y1 - y0, **kw)
        fx0, fy0, fx1, fy1 = frame_rect
        m = self.warp.map[fy0:fy1, fx0:fx1]
        return cv2.remap(
            z,
            m[..., 0] - np.float32(x0),
            m[..., 1] - np.float32(y0),
            cv2.INTER_NEAREST,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )

    def _drawn_depth(self, frame_rect: Rect, latest) -> np.ndarray | None:
        """The objects' depth (h, w) float32 in `frame_rect` (0 = none) where the composite drew them at this
        pose (`latest`: `OcclusionRenderer.latest` of this pose; its patches' depth where their coverage is
        > 0, grown by a pixel, the farther depth winning, so that a silhouette pixel whose depth sample
        missed the object still has one); None without such a render (lens distortion: its patches are the
        pinhole canvas's)."""
        import cv2

        if self.warp is not None or latest is None:
            return None
        fx0, fy0, fx1, fy1 = frame_rect
        z = np.zeros((fy1 - fy0, fx1 - fx0), np.float32)
        for p in latest[1]:
            if p.depth is None:
                return None
            x0, y0, x1, y1 = p.roi
            ix0, iy0, ix1, iy1 = max(x0, fx0), max(y0, fy0), min(x1, fx1), min(y1, fy1)
            if ix0 >= ix1 or iy0 >= iy1:
                continue
            src = (slice(iy0 - y0, iy1 - y0), slice(ix0 - x0, ix1 - x0))
            z[iy0 - fy0 : iy1 - fy0, ix0 - fx0 : ix1 - fx0] = np.where(p.alpha[src] > 0, p.depth[src], 0.0)
        return cv2.dilate(z, np.ones((3, 3), np.uint8))

    def _matte(self, frame: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(h, w) float32 in [0, 1]: the binary mask with its edges snapped to the frame's (guided filter,
        computed only around the edges: inside the eroded mask it is 1, outside the dilated mask 0)."""
        import cv2

        r = max(2, round(self.cfg.snap_radius_720 * self.height / 720.0))
        k = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
        m8 = mask.astype(np.uint8)
        inner = cv2.erode(m8, k) > 0
        outer = cv2.dilate(m8, k) > 0
        q = inner.astype(np.float32)
        ys, xs = np.nonzero(outer & ~inner)
        if len(ys) == 0:
            return q
        h, w = mask.shape
        y0, y1 = max(ys.min() - 2 * r, 0), min(ys.max() + 2 * r + 1, h)
        x0, x1 = max(xs.min() - 2 * r, 0), min(xs.max() + 2 * r + 1, w)
        sub = (slice(y0, y1), slice(x0, x1))
        g = colour_guided_filter(
            frame[sub].astype(np.float32) / 255.0, mask[sub].astype(np.float32), r, self.cfg.snap_eps
        )
        band = outer[sub] & ~inner[sub]
        q[sub][band] = np.clip(g[band], 0.0, 1.0)
        return q

    def _carried(self, cam_from_world: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(H, W) bool: last frame's foreground carried by the camera's rotation since (the homography
        K R K^-1 of the pinhole: a thing's own walk and the translation's parallax are a few pixels, which
        the detector's carry and today's evidence take up); and last frame's pixels (H, W, 3) carried the
        same way when the detector follows a thing's motion (`DetectConfig.hold_search_px`), else None."""
        import cv2

        if self.previous_pose is None or not self.previous.any():
            return self.previous, None
        R = cam_from_world[:3, :3] @ self.previous_pose[:3, :3].T
        K = self.occ.K.copy()
        K[:2, 2] -= 0.5  # OpenCV's pixel centres
        H = K @ R @ np.linalg.inv(K)  # with lens distortion, the pinhole's motion (near enough for a carry)
        size = (self.width, self.height)
        # the bool mask's bytes warped as 0 / 1 and read back as bool (a nearest warp only copies them): no
        # full-frame conversion either way
        mask = cv2.warpPerspective(self.previous.view(np.uint8), H, size, flags=cv2.INTER_NEAREST).view(bool)
        rgb = None
        if self.previous_rgb is not None and self.cfg.detect.hold_px >= 0 and self.cfg.detect.hold_search_px > 0:
            rgb = cv2.warpPerspective(self.previous_rgb, H, size, flags=cv2.INTER_LINEAR)
        return mask, rgb

    def _fit_excluded(self, prev: np.ndarray) -> np.ndarray | None:
        """(h, w) bool: the pixels of a region that the frame's exposure fit leaves out, last frame's
        foreground there `prev` (h, w) bool (carried) grown by the detector's carry (the thing walked); None
        where there was none."""
        import cv2

        if not prev.any():
            return None
        return cv2.dilate(prev.astype(np.uint8), _disc(self.cfg.detect.carry_px)) > 0

    def __call__(self, rgb: np.ndarray, cam_from_world: np.ndarray) -> FrameMoving:
        """What moves in frame `rgb` (H, W, 3) uint8 seen from `cam_from_world` (4, 4), near the objects:
        `find(rgb, render_plates(cam_from_world))`, the GL work then the CPU work."""
        t0 = time.perf_counter()
        out = self.find(rgb, self.render_plates(cam_from_world))
        out.seconds = time.perf_counter() - t0
        return out

    def find(self, rgb: np.ndarray, plates: FramePlates) -> FrameMoving:
        """The frame's CPU work on the plates `render_plates` drew for it: comparison, contact depth, matte.
        Frames must come in video order (the detector's state: last frame's foreground and gain).

        Returns the matte of what was found and `hide` (H, W) float32 in [0, 1]: how much of each pixel is a
        thing nearer than the virtual surface there (the composite shows the frame there, `apply_hide`).
        Touches GL only with lens distortion where a blob has a contact (the objects' depth, drawn).
        """
        import cv2

        t0 = time.perf_counter()
        cam_from_world = plates.cam_from_world
        s = self.cfg.scale
        out = FrameMoving(
            np.zeros((self.height, self.width), np.uint8), np.zeros((self.height, self.width), np.float32)
        )
        fg_full = np.zeros((self.height, self.width), bool)
        items = [
            (k, rect, got)
            for k, (rect, raw) in enumerate(zip(plates.regions, plates.raw, strict=True))
            if (got := self._plate(rect, raw, rgb)) is not None
        ]
        previous, previous_rgb = self._carried(cam_from_world)
        prevs = [
            previous[fy0:fy1, fx0:fx1][s // 2 :: s, s // 2 :: s][: small.shape[0], : small.shape[1]]
            for *_, ((fx0, fy0, fx1, fy1), _, small, *_) in items
        ]
        if items:
            gains = self.detector.fit(
                [g[2] for *_, g in items],
                [g[3] for *_, g in items],
                [g[4] > 0 for *_, g in items],
                [self._fit_excluded(p) for p in prevs],
            )
        r = max(2, round(self.cfg.snap_radius_720 * self.height / 720.0))
        k = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
        for (k_region, rect, ((fx0, fy0, fx1, fy1), crop, small, plate, depth, uv)), prev in zip(
            items, prevs, strict=True
        ):
            out.region_px += crop.shape[0] * crop.shape[1]
            before = None
            if previous_rgb is not None:
                before = previous_rgb[fy0:fy1, fx0:fx1]
                before = cv2.resize(before, small.shape[1::-1], interpolation=cv2.INTER_AREA) if s > 1 else before
            mask, info = self.detector.detect(small, plate, depth > 0, prev, gains[:2], before)
            if not mask.any():
                continue
            z_small, blobs = blob_depths(
                mask,
                depth,
                uv,
                self.occ.K,
                cam_from_world,
                self.up,
                probe_px=(max(1, 3 // s), max(2, 10 // s)),
                split_jump=self.cfg.split_jump,
            )
            z = np.where(np.isfinite(z_small), z_small, 1e30).astype(np.float32)
            if s > 1:
                size = (fx1 - fx0, fy1 - fy0)
                mask = cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_LINEAR) > 0.5
                z = cv2.resize(z, size, interpolation=cv2.INTER_NEAREST)
            fg_full[fy0:fy1, fx0:fx1] |= mask  # the detector's state: what was found, not shrunk
            if self.cfg.shrink_px > 0:
                mask = shrink_found(mask, info["strong"], self.cfg.shrink_px, crop, self.cfg.shrink_keep)
            matte = self._matte(crop, mask)
            # the matte reaches a little beyond the mask: the nearest blob's depth holds there too (min filter)
            z = cv2.erode(z, k)
            near = z <= 0.0  # no visible contact: in front of everything
            if any(b.contact is not None for b in blobs):
                if plates.virtual is not None:
                    zv = plates.virtual[k_region]
                else:
                    zv = self._virtual_depth(rect, (fx0, fy0, fx1, fy1), cam_from_world, plates.latest)
                near |= (zv > 0) & (z < zv)
            region = (slice(fy0, fy1), slice(fx0, fx1))
            out.hide[region] = np.maximum(out.hide[region], matte * near)
            b = out.hide_box
            out.hide_box = (
                (fx0, fy0, fx1, fy1) if b is None else (min(b[0], fx0), min(b[1], fy0), max(b[2], fx1), max(b[3], fy1))
            )
            out.matte[region] = np.maximum(out.matte[region], np.rint(matte * 255).astype(np.uint8))
        self.previous, self.previous_pose, self.previous_rgb = fg_full, np.asarray(cam_from_world, float), rgb
        b = out.hide_box  # the foreground lies in the regions written, all inside it
        out.foreground_px = 0 if b is None else int(np.count_nonzero(fg_full[b[1] : b[3], b[0] : b[2]]))
        out.seconds = time.perf_counter() - t0
        return out

    def close(self) -> None:
        self.plate.close()
