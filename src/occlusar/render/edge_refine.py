"""Occlusion edges refined against the video frame: the scene mesh's silhouette snapped to the image's edges.

The depth-mask pass decides per multisample whether the scene mesh hides a virtual object, so an occlusion
edge sits where the reconstructed mesh's silhouette falls: a pixel or more off the real object's outline
where the mesh is fattened, eroded or rounded (depth-map edges, Poisson corners). The frame itself shows the
real outline. Along the occlusion edges only (pixels covered by an object, within `band_px` of both its
visible and its hidden part) the visible share of the object's coverage is passed through a colour-guided
filter (He et al., "Guided Image Filtering", TPAMI 2013) with the frame as the guide: a locally linear
model of the frame's colours, so the edge moves onto the nearby colour edge and comes out anti-aliased.
The filter is then run again (`passes_720` in all at 720 lines, fewer in smaller frames, whose edges are
fewer pixels off), each time on its own output thresholded at one half inside the band (the mesh's share outside it): each pass fits the colour model to a mask nearer the real outline, so the
edge settles on the colour edge rather than half-way between it and the mesh's silhouette.
Then `fine_passes_720` more at half the radius fit the edge closer to it, and a small median of the result
inside the band takes out the notches and spurs a pixel or two wide where the filter followed the scene's
texture.
The objects' own outlines, and everything farther than `band_px` from an occlusion edge, are unchanged.

Inputs are one patch of `OcclusionRenderer.render_occluded` and the same patch rendered without the scene
(the object's whole coverage and colour), plus the frame under the patch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .composite import Occluded


@dataclass(frozen=True)
class EdgeRefine:
    """Guided-filter parameters, in pixels of a 720-line frame (scaled with the frame height)."""

    radius_720: float = 12.0
    """Window radius of the guided filter. With one pass a wider window paid while the mesh's edges are off
    and cost where they are exact (720p generator scene, boundary IoU at radius 12 / 16 / 24: reconstructed
    mesh, tracked poses 0.7669 / 0.7713 / 0.7730; true mesh, true poses 0.870 / 0.856 / 0.836); the repeated
    passes move the edge the rest of the way, and then 12 is best (docs/benchmarks.md, Composite)."""
    passes_720: float = 4.0
    """Passes of the filter at 720 lines (scaled with the frame height, at least 1); after the first, each filters
    the previous pass thresholded at one half. At 240 lines with an exact mesh 4 passes cost pooled IoU (0.973
    against 0.975 or more with 1 or 2: tests/render/test_composite_synth.py)."""
    fine_passes_720: float = 4.0
    """Passes at half the radius after those (scaled with the frame height like them, none below 90 lines): the
    wide window finds the colour edge, the narrow one fits it closer (720p generator scenes, reconstructed mesh
    and tracked poses, boundary IoU with 0 / 2 / 4 of them: 0.8021 / 0.8077 / 0.8090 on seed 0, 0.8187 /
    0.8222 / 0.8227 on seed 23; docs/benchmarks.md, Composite)."""
    band_720: float = 4.0
    """How far from an occlusion edge visibility may change."""
    median_720: float = 3.0
    """Window of a median of the final visible share inside the band (scaled with the frame height like the
    others, none below 3 px, at most 5): the colour model also follows the real scene's texture near its
    edges, into notches and spurs a pixel or two wide that the real outline does not have; the median removes
    them. 720p generator scenes, reconstructed mesh and tracked poses, boundary IoU without / with: seed 0
    0.8401 / 0.8427, seed 23 0.8500 / 0.8537, seed 41 0.7991 / 0.8017 (a median of each pass's thresholded
    input instead: 0.8398 / 0.8509 / 0.8000; docs/benchmarks.md, Composite)."""
    eps: float = 3e-4
    """Regularisation (colour variance, colours in 0..1): smaller follows weaker edges."""

    def sizes(self, frame_height: int) -> tuple[int, int]:
        """(radius, band) in pixels for frames `frame_height` pixels high (at least 1 and 2)."""
        s = frame_height / 720.0
        return max(2, round(self.radius_720 * s)), max(1, round(self.band_720 * s))

    def passes(self, frame_height: int) -> int:
        """Passes of the filter for frames `frame_height` pixels high (at least 1)."""
        return max(1, round(self.passes_720 * frame_height / 720.0))

    def median(self, frame_height: int) -> int:
        """The median's window in pixels for frames `frame_height` pixels high: 3 or 5, 0 = none."""
        k = round(self.median_720 * frame_height / 720.0)
        return 0 if k < 3 else min(5, k | 1)  # odd; OpenCV's float median takes 3 and 5

    def fine(self, frame_height: int) -> tuple[int, int]:
        """(passes, radius) of the narrow window for frames `frame_height` pixels high (passes may be 0)."""
        return round(self.fine_passes_720 * frame_height / 720.0), max(
            2, round(self.radius_720 * frame_height / 1440.0)
        )


def _box(x: np.ndarray, r: int) -> np.ndarray:
    import cv2

    return cv2.boxFilter(x, -1, (2 * r + 1, 2 * r + 1), borderType=cv2.BORDER_REFLECT)


class GuidedFilter:
    """The colour-guided filter of one guide (h, w, 3) float32 in 0..1, for any number of inputs: the guide's
    window means and its colour covariances' adjugate are computed once, each input costs 8 box filters.

    Per window, src ~ a . guide + b (least squares, ridge `eps`); the output averages the windows' models.
    """

    def __init__(self, guide: np.ndarray, radius: int, eps: float):
        self.radius = radius
        guide = np.asarray(guide, np.float32)
        g = [np.ascontiguousarray(guide[..., i]) for i in range(3)]  # planes: the products stream through memory
        mg = [_box(x, radius) for x in g]  # the box filter sums each channel on its own: the (h, w, 3) box's bits
        self.planes, self.mean_planes = g, mg
        var = {}  # the colour covariance per window: a symmetric 3x3, its six entries (h, w)
        for i in range(3):
            for j in range(i, 3):
                v = _box(g[i] * g[j], radius)
                v -= mg[i] * mg[j]
                v64 = v.astype(np.float64)
                if i == j:
                    v64 += eps
                var[i, j] = v64
        self._solve = _Sym3Solver(var)

    def __call__(self, src: np.ndarray) -> np.ndarray:
        """The filtered `src` (h, w) float32.

        Plane by plane: the colour channels' products, boxes and sums are the (h, w, 3) expressions'
        (`_box(g * p[..., None], r) - mg * mp[..., None]`, the solve, `mp - _dot3(a, mg)`, `_dot3(_box(a, r),
        g) + _box(b, r)`) element for element, in the same order (the box filter sums each channel on its
        own), so the same bits, without the strided channel reads and the interleaving copies."""
        g, mg, r = self.planes, self.mean_planes, self.radius
        p = np.ascontiguousarray(src, np.float32)
        mp = _box(p, r)
        t = np.empty_like(mp)
        cov = []
        for k in range(3):
            c = _box(np.multiply(g[k], p, out=t), r)
            c -= np.multiply(mg[k], mp, out=t)
            cov.append(c)
        a = self._solve.planes(cov, np.float32)  # in float64
        b = mp - _dot3_planes(a, mg, t)
        return _dot3_planes([_box(x, r) for x in a], g, t) + _box(b, r)


def _dot3(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Per pixel x . y of (h, w, 3) float32 arrays, summed in the order of `(x * y).sum(-1)` (the same bits)
    without numpy's slow reduction over a 3-long axis."""
    return x[..., 0] * y[..., 0] + x[..., 1] * y[..., 1] + x[..., 2] * y[..., 2]


def _dot3_planes(x: list, y: list, t: np.ndarray) -> np.ndarray:
    """`_dot3` of (h, w, 3) arrays given as their three (h, w) planes each (the same bits); `t` scratch."""
    out = np.multiply(x[0], y[0])
    out += np.multiply(x[1], y[1], out=t)
    out += np.multiply(x[2], y[2], out=t)
    return out


def guided_filter(guide: np.ndarray, src: np.ndarray, radius: int, eps: float) -> np.ndarray:
    """Colour-guided filter of `src` (h, w) float32 with `guide` (h, w, 3) float32 in 0..1; returns (h, w)."""
    return GuidedFilter(guide, radius, eps)(src)


class _Sym3Solver:
    """x (h, w, 3) with M x = rhs per pixel, M symmetric 3x3 given by its entries m[i, j] (i <= j), (h, w) each.

    Cramer's rule with the adjugate, in float64: several times faster than a batched LAPACK solve of the
    same system, as exact as float32's own rounding; the adjugate is kept for further right-hand sides.
    Each product and sum is one numpy operation into a reused plane (the same operations in the same order
    as `(c00 * x + c01 * y + c02 * z) * inv_det`, so the same bits): the temporaries of that expression and
    the strided (h, w, 3) layout cost about 5x the arithmetic."""

    def __init__(self, m: dict):
        a, b, c, d, e, f = m[0, 0], m[0, 1], m[0, 2], m[1, 1], m[1, 2], m[2, 2]
        t = np.empty_like(a)
        self.c00, self.c01, self.c02 = _sub_prod(d, f, e, e, t), _sub_prod(c, e, b, f, t), _sub_prod(b, e, c, d, t)
        self.c11, self.c12, self.c22 = _sub_prod(a, f, c, c, t), _sub_prod(b, c, a, e, t), _sub_prod(a, d, b, b, t)
        det = np.multiply(a, self.c00)
        det += np.multiply(b, self.c01, out=t)
        det += np.multiply(c, self.c02, out=t)
        self.inv_det = np.divide(1.0, det, out=det)

    def __call__(self, rhs: np.ndarray, dtype=None) -> np.ndarray:
        """x (h, w, 3) of rhs (h, w, 3), computed in float64; returned as `dtype` (default rhs's)."""
        out = np.empty(rhs.shape, dtype or rhs.dtype)
        for k, plane in enumerate(self.planes([rhs[..., k] for k in range(3)], dtype or rhs.dtype)):
            out[..., k] = plane
        return out

    def planes(self, rhs: list, dtype) -> list:
        """`__call__` of rhs given as its three (h, w) planes, x returned as three planes of `dtype`."""
        x, y, z = (v.astype(np.float64) for v in rhs)
        acc, t = np.empty_like(x), np.empty_like(x)
        rows = ((self.c00, self.c01, self.c02), (self.c01, self.c11, self.c12), (self.c02, self.c12, self.c22))
        out = []
        for ca, cb, cc in rows:
            np.multiply(ca, x, out=acc)
            acc += np.multiply(cb, y, out=t)
            acc += np.multiply(cc, z, out=t)
            acc *= self.inv_det
            out.append(acc.astype(dtype))
        return out


def _sub_prod(p: np.ndarray, q: np.ndarray, r: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """p * q - r * s (a new array), with `t` as scratch."""
    out = np.multiply(p, q)
    out -= np.multiply(r, s, out=t)
    return out


def _solve_sym3(m: dict, rhs: np.ndarray) -> np.ndarray:
    """`_Sym3Solver(m)(rhs)`: one right-hand side."""
    return _Sym3Solver(m)(rhs)


def occlusion_band(visible: np.ndarray, covered: np.ndarray, band_px: int) -> np.ndarray:
    """(h, w) bool: covered pixels within `band_px` of both a visible and a hidden covered pixel.

    visible, covered: (h, w) bool (visible implies covered); hidden = covered and not visible.
    """
    import cv2

    k = np.ones((2 * band_px + 1, 2 * band_px + 1), np.uint8)
    hidden = covered & ~visible
    near_hidden = cv2.dilate(hidden.astype(np.uint8), k).astype(bool)
    near_visible = cv2.dilate(visible.astype(np.uint8), k).astype(bool)
    return covered & near_hidden & near_visible


def _repeat_passes(gf: GuidedFilter, q: np.ndarray, share: np.ndarray, band: np.ndarray, n: int) -> np.ndarray:
    """`n` more passes of `gf`, each on the previous result (h, w) thresholded at one half inside `band`
    (h, w) bool and the mesh's `share` (h, w) outside it: the edge settles on the colour edge."""
    for _ in range(n):
        q = np.clip(gf(np.where(band, q >= 0.5, share).astype(np.float32)), 0.0, 1.0)
    return q


def refine_patch(
    frame_rgb: np.ndarray, occluded: Occluded, unoccluded: Occluded, params: EdgeRefine, mask_threshold: int = 128
) -> Occluded:
    """`occluded` with its occlusion edges moved onto the edges of the frame (see the module docstring).

    frame_rgb: (H, W, 3) uint8, the whole frame; the patches: the same `roi`, rendered with and without the
    scene (premultiplied colour, coverage). Returns a new patch (the inputs are not changed).
    """
    x0, y0, x1, y1 = occluded.roi
    if unoccluded.roi != occluded.roi:
        raise ValueError(f"patches differ: {occluded.roi} vs {unoccluded.roi}")
    cover = unoccluded.alpha
    covered = cover >= mask_threshold
    visible = occluded.alpha >= mask_threshold
    radius, band_px = params.sizes(frame_rgb.shape[0])
    band = occlusion_band(visible, covered, band_px)
    if not band.any():
        return occluded
    # the filter runs on the band's bounding box plus the window, not the whole patch
    ys, xs = np.nonzero(band)
    m = radius + band_px
    by0, by1 = max(ys.min() - m, 0), min(ys.max() + m + 1, band.shape[0])
    bx0, bx1 = max(xs.min() - m, 0), min(xs.max() + m + 1, band.shape[1])
    sub = (slice(by0, by1), slice(bx0, bx1))
    share = np.where(cover[sub] > 0, occluded.alpha[sub].astype(np.float32) / np.maximum(cover[sub], 1), 0.0)
    guide = frame_rgb[y0 + by0 : y0 + by1, x0 + bx0 : x0 + bx1].astype(np.float32) / 255.0
    b = band[sub]
    gf = GuidedFilter(guide, radius, params.eps)
    q = np.clip(gf(share.astype(np.float32)), 0.0, 1.0)
    q = _repeat_passes(gf, q, share, b, params.passes(frame_rgb.shape[0]) - 1)
    fine_passes, fine_radius = params.fine(frame_rgb.shape[0])
    if fine_passes > 0:
        q = _repeat_passes(GuidedFilter(guide, fine_radius, params.eps), q, share, b, fine_passes)
    k = params.median(frame_rgb.shape[0])
    if k:
        import cv2

        q = np.where(b, cv2.medianBlur(np.ascontiguousarray(q, np.float32), k), q)
    alpha, rgb = occluded.alpha.copy(), occluded.rgb.copy()
    a_sub, rgb_sub = alpha[sub], rgb[sub]
    w = q[b]
    a_sub[b] = np.rint(cover[sub][b] * w).astype(np.uint8)
    rgb_sub[b] = np.rint(unoccluded.rgb[sub][b] * w[:, None]).astype(np.uint8)
    return Occluded(occluded.roi, rgb, alpha, occluded.in_view, occluded.render_s)
