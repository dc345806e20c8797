"""What is not the scene: a video frame compared with its background plate (the textured reconstruction).

Pure numpy / OpenCV on one image region. The comparison has to survive what differs between a render of
the reconstruction and the real frame when nothing moved:

* exposure and white balance (a phone changes them along a video; the texture is an average of photos):
  a per-channel gain fitted robustly on the pixels that agree (`fit_gain`);
* a pixel or two of misregistration (tracking, mesh): the frame is compared with the range of the plate
  over a small window, not with the plate pixel (`range_difference`; beside a strong edge of the plate,
  with the segment between its two sides, `edge_difference`), and the local structure (a census of
  signs of grey differences) with the best of the plate's small shifts (`census_difference`);
* texture seams, specular highlights and noise: a pixel is foreground only where colour and structure both
  differ (or colour differs very strongly), evidence is pooled over a window, and thin or small blobs are
  removed (`cleanup`).

`MoverDetector` keeps the state along a video: the previous frame's foreground (a weaker threshold holds a
region that was foreground, hysteresis in time) and the previous gain (one per frame, fitted over all its
regions; the start of the next fit, and kept when a mover covers most of the view).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from occlusar.moving.medians import median_last


@dataclass(frozen=True)
class DetectConfig:
    """Thresholds of the comparison; lengths in pixels of the region as given (the caller's working scale)."""

    tolerance_px: int = 2
    """Misregistration the comparison forgives: the plate's min/max over a (2t+1)^2 window."""
    edge_span: float = 30.0
    """Where the plate's colours over the window span more than this (grey levels, a channel) along one
    segment, the frame is compared with that segment (`edge_difference`); 0: not done."""
    edge_line: float = 8.0
    """The window's plate colours must lie within this (grey levels, RMS) of that segment: an edge between
    two surfaces, not a texture."""
    edge_spill: float = 0.5
    """That comparison counts only where it is at least this share of the largest `range_difference` among
    the pixel's 8 neighbours: beside a thing of a very different colour the blur carries a little of it
    into the scene's pixels, off the segment too."""
    noise_grey: float = 10.0
    """Grey levels (0-255) of difference that are never foreground (encoder noise, texture blur)."""
    strong: float = 3.0
    """A seed pixel: colour difference beyond the tolerance, in units of the agreeing pixels' noise."""
    weak: float = 1.5
    """A pixel joins a seeded region (or keeps last frame's foreground) above this."""
    very_strong: float = 6.0
    """Colour alone is enough above this (a flat mover over a flat surface has no structure to differ)."""
    structure: float = 0.35
    """Share of census signs that must differ, at the plate's best small shift, besides the colour."""
    census_deadband: float = 6.0
    """Grey difference (0-255) below which a census sign is 'equal': flat regions agree whatever the noise."""
    pool_px: int = 2
    """Evidence is pooled over a (2p+1)^2 window (majority), before the hysteresis."""
    min_area: float = 0.004
    """Foreground blobs smaller than this share of the region are dropped."""
    min_interior_px: int = 0
    """Blobs that do not touch the region's border (a thing entering it does) must have this many pixels:
    a small blob inside is more often a part of the scene the reconstruction missed (a thin object) than a
    thing that moved (set by the caller from the frame's size)."""
    born_at_border: bool = True
    """A blob inside the region (not touching its border) counts only when it grew from last frame's
    foreground (`cleanup`)."""
    open_px: int = 2
    """Morphological opening radius: removes lines thinner than 2r+1 (seams, silhouettes off by a pixel)."""
    close_px: int = 3
    """Morphological closing radius, each blob on its own (`close_apart`): fills a thing's cracks and notches
    narrower than 2r+1."""
    carry_px: int = 6
    """Last frame's foreground, dilated by this, may hold the weak threshold (the mover moved a little)."""
    background_colour: float = 0.0
    """A pixel the plate explains (`hold_px`): its colour within the plate's range, this many noise units..."""
    background_structure: float = 0.35
    """...and at most this share of census signs differing."""
    hold_px: int = -1
    """Last frame's foreground eroded by this stays foreground unless the plate explains the pixel (colour
    in range, structure the same); -1: not held."""
    column_fill: bool = True
    """Each blob solid between its top and bottom pixel in every image column (`column_fill`): the shape of an
    upright thing, against notches where its colours match the wall behind it."""
    gap_fill: bool = True
    """A pixel that was foreground last frame, with today's foreground above and below it in its column, is
    foreground (`gap_fill`): a gap that camouflage cuts across an upright thing for a frame, which neither
    the hole fill (it opens to the side) nor the column fill (it splits the blob in two) closes."""
    gap_fill_top: bool = True
    """With `gap_fill`: for a blob that reaches the region's top row, that row counts as foreground above
    (`gap_fill`'s `top`): a thing standing above the region loses its top to camouflage in a notch open to
    the region's top (and to its side at a corner), which only last frame's foreground, there up to the top,
    can close."""
    side_step_px: int = 4
    """For a blob that reaches the region's top row: where its outline on one side steps inward by at least
    this many pixels from one row to the row above (`side_fill`), the rows above are filled out to the
    outline below, if the plate explains at most `side_explained` of the pixels added (0: not done)."""
    side_explained: float = 0.5
    """The largest share of a side fill's pixels that the plate may explain (`evidence`'s background)."""
    refill_holes: bool = True
    """After the gap and side fills, the holes their additions enclose are filled too (`fill_holes`)."""
    hold_search_px: int = 0
    """With `hold_px` and last frame's pixels: the held foreground first follows the thing's own motion,
    found by matching last frame's foreground pixels in this frame within +-this many pixels (0: held
    where it was, which holds the trailing edge of a thing walking away)."""


def _grey(rgb: np.ndarray) -> np.ndarray:
    return rgb @ np.array([0.299, 0.587, 0.114], np.float32)


def _sum_rows(x: np.ndarray) -> np.ndarray:
    """(C,) the sums of the rows of x (C, N), each taken in the order of its elements (a running sum): the
    same values as the sums down the columns of x.T (N, C), which numpy takes row after row, at a fraction
    of their cost (numpy's own sum along a row adds in pairs, another rounding)."""
    return np.add.accumulate(x, axis=1)[:, -1]


def _channel_max(x: np.ndarray) -> np.ndarray:
    """(...) the largest of the 3 channels of x (..., 3), e.g. (h, w, 3) or (N, 3): the same values as OpenCV's reduction over the
    pixels' 3 values (exact), at a quarter of its cost on a region (numpy's max over a short inner axis costs
    ten times more)."""
    return np.maximum(np.maximum(x[..., 0], x[..., 1]), x[..., 2])


def _max_of_rows(x: np.ndarray) -> np.ndarray:
    """(N,) the largest of the 3 rows of x (3, N)."""
    return np.maximum(np.maximum(x[0], x[1]), x[2])


def _min_of_rows(x: np.ndarray) -> np.ndarray:
    """(N,) the smallest of the 3 rows of x (3, N)."""
    return np.minimum(np.minimum(x[0], x[1]), x[2])


def fit_gain(
    frame: np.ndarray, plate: np.ndarray, valid: np.ndarray, start: np.ndarray | None = None, iterations: int = 3
) -> tuple[np.ndarray, float, np.ndarray]:
    """Per-channel photometric gain, frame ~ gain * plate, fitted on the pixels that agree.

    frame, plate: (h, w, 3) float32, 0-255; valid: (h, w) bool, where the plate shows the scene. `start`:
    the previous frame's gain (3,) (exposure drifts smoothly: its inliers are today's, even where a mover
    covers most of the view), else the median ratio starts it (robust while less than half the pixels
    disagree). Each iteration keeps the pixels within 3 robust sigmas (12 to 30 grey levels) in every
    channel and solves least squares on them. A gain alone, no offset: an offset fitted on a small or
    low-contrast region trades against the gain and runs away. Returns gain (3,), the residual sigma (grey
    levels) and the (h, w) bool mask of the agreeing pixels. Where fewer than 30 pixels agree with the start
    (a mover fills the view), there is no fit: the start (else 1), sigma 8 and no agreeing pixel, so that the
    caller keeps the last frame's exposure and noise.
    """
    # the pixels as (3, N), a row per channel: the medians' partitions and the sums run along contiguous
    # memory, with the same values (order statistics are exact; the sums are running sums in the pixels'
    # order, as numpy sums the columns of an (N, 3) array)
    f = np.ascontiguousarray(frame[valid].T, np.float64)
    p = np.ascontiguousarray(plate[valid].T, np.float64)
    # saturated or black: no gain (the 3 channels compared one by one: a reduction over a short axis is slow)
    ok = (_max_of_rows(f) < 250) & (_min_of_rows(f) > 3) & (_max_of_rows(p) < 252) & (_min_of_rows(p) > 8)
    agree = np.zeros(valid.shape, bool)
    failed = (np.ones(3) if start is None else np.asarray(start, float)), 8.0, agree
    if ok.sum() < 50:
        return failed
    f, p = f[:, ok], p[:, ok]
    gain = np.asarray(start, float).copy() if start is not None else median_last(f / p)
    sigma = 8.0
    inl = None
    for _ in range(iterations):
        r = f - gain[:, None] * p
        mad = median_last(np.abs(r - median_last(r)[:, None])) * 1.4826
        sigma = float(max(np.max(mad), 1.0))
        # capped: where a mover covers most of the region its residuals must not widen the inlier band
        cand = _max_of_rows(np.abs(r)) < min(max(3.0 * sigma, 12.0), 30.0)
        if cand.sum() < 30:
            break
        inl = cand
        pi = p[:, inl]
        gain = _sum_rows(f[:, inl] * pi) / np.maximum(_sum_rows(pi**2), 1e-9)
    if inl is None:
        # not even the first step found 30 pixels that agree (a mover fills the view): no fit, and none of
        # the pixels agree; their residuals are the mover's, not noise, and must not become the sigma
        return failed
    gain = np.clip(gain, 0.3, 3.0)
    # the noise of the agreeing pixels (not of all: a mover's residuals are not noise)
    r = f[:, inl] - gain[:, None] * p[:, inl]
    sigma = float(max(np.max(median_last(np.abs(r - median_last(r)[:, None])) * 1.4826), 1.0))
    idx = np.flatnonzero(valid.ravel())[ok]
    agree.ravel()[idx[inl]] = True
    return gain, sigma, agree


def range_difference(frame: np.ndarray, plate: np.ndarray, tolerance_px: int) -> np.ndarray:
    """(h, w) float32: per pixel, how far the frame's colour lies outside the plate's range over a window.

    frame, plate: (h, w, 3) float32 (the plate already normalised); the range is each channel's min and max
    over a (2t+1)^2 window, so a plate off by up to t pixels still contains the frame's value at an edge.
    The largest channel's distance, 0 inside the range.
    """
    return _range_difference(frame, plate, tolerance_px)[0]


def _range_difference(frame: np.ndarray, plate: np.ndarray, tolerance_px: int) -> tuple:
    """`range_difference` and the window's range it used: (d (h, w), lo (h, w, 3), hi (h, w, 3)) float32."""
    import cv2

    k = np.ones((2 * tolerance_px + 1,) * 2, np.uint8)
    lo, hi = cv2.erode(plate, k), cv2.dilate(plate, k)
    d = _channel_max(cv2.max(cv2.subtract(lo, frame), cv2.subtract(frame, hi)))
    return np.maximum(d, 0.0).astype(np.float32), lo, hi


def edge_difference(
    frame: np.ndarray,
    plate: np.ndarray,
    d: np.ndarray,
    tolerance_px: int,
    span: float,
    line: float,
    floor: float = 0.0,
    spill: float = 0.0,
    where: np.ndarray | None = None,
    window: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """(h, w) float32: `d` (`range_difference` of frame and plate) raised where the window spans an edge.

    Beside an edge of the plate between two surfaces (a light and a dark one) each channel's range over
    the window spans both, and a thing of a colour in between (most are) lies inside it: its outline is
    cut back by the tolerance wherever it stands by such an edge. A plate off by a pixel or two shows the
    frame a blend of the two surfaces, a colour on the segment between them; a thing's colour lies off
    it. Where the window's colours span more than `span` grey levels in a channel and lie along one line
    (their spread off the range's diagonal, the diagonal whose channels rise together as they do in the
    window, at most `line` grey levels RMS: an edge between two surfaces, not a texture), the difference
    is the frame's distance to that diagonal's segment (the largest channel of the residual), or to the
    nearest of the window's colours where that is less. It replaces `d` where it is more than `d`, than
    `floor` (the caller's noise floor, below which a difference counts as none) and than `spill` times
    the largest `d` among the pixel's 8 neighbours: beside a thing of a very different colour the blur
    carries a little of it into the scene's pixels, which then lie off the segment too. Only at the
    pixels `where` (h, w) bool holds (None: everywhere). frame, plate: (h, w, 3) float32; d: (h, w) float32;
    window: the plate's (lo, hi) (h, w, 3) float32 over the window, as `range_difference` found them (None:
    found here).
    """
    import cv2

    t = tolerance_px
    n = 2 * t + 1
    if window is None:
        k = np.ones((n, n), np.uint8)
        lo, hi = cv2.erode(plate, k), cv2.dilate(plate, k)
    else:
        lo, hi = window
    frame = np.ascontiguousarray(frame, np.float32)
    if where is None:
        ys, xs = np.nonzero(np.ones(d.shape, bool))
    else:
        ys, xs = np.nonzero(where)  # (the tests below only there: the same values as over the whole region)
    lo_at, hi_at = lo[ys, xs], hi[ys, xs]
    wide = _channel_max(hi_at - lo_at)
    # the nearest of the window's colours is no farther than the plate's own pixel: where that is within
    # the floor, so is the result
    near0 = _channel_max(np.abs(frame[ys, xs] - plate[ys, xs]))
    d_at = d[ys, xs]
    cand = (wide > span) & (near0 >= floor) & (near0 > d_at)
    if spill > 0:
        # beside a pixel that differs far more (a thing of a very different colour), a pixel's difference
        # is its colour carried over by the blur, not a thing's own (the result is at most near0)
        big = cv2.dilate(d, np.ones((3, 3), np.uint8))[ys, xs]
        cand &= near0 >= spill * big
        big = big[cand]
    ys, xs, lo_at, hi_at, d_at = ys[cand], xs[cand], lo_at[cand].T, hi_at[cand].T, d_at[cand]
    if len(ys) == 0:
        return d
    # the window's colours at those pixels, (3, m, n * n): one row of the window per channel and pixel, each
    # row contiguous (the means below sum along it as a per-channel (m, n * n) array would)
    h, w = d.shape
    pad = cv2.copyMakeBorder(np.ascontiguousarray(plate, np.float32), t, t, t, t, cv2.BORDER_REPLICATE)
    wp = w + 2 * t
    at = (ys * wp + xs)[:, None] + (np.arange(n)[:, None] * wp + np.arange(n)[None, :]).reshape(1, -1)
    win = np.ascontiguousarray(pad.transpose(2, 0, 1).reshape(3, -1)[:, at])
    f = frame[ys, xs].T  # (3, m)
    mean = win.mean(axis=2)
    # the window's colour covariance, pairs (0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (2, 0)
    i, j = [0, 1, 2, 0, 1, 2], [0, 1, 2, 1, 2, 0]
    cov = (win[i] * win[j]).mean(axis=2) - mean[i] * mean[j]
    pair = {(0, 0): 0, (1, 1): 1, (2, 2): 2, (0, 1): 3, (1, 2): 4, (2, 0): 5}
    c = np.empty((3, 3, len(ys)), np.float32)  # c[i, j]: the covariance of channels i and j
    for (i, j), k in pair.items():
        c[i, j] = c[j, i] = cov[k]
    # each channel's covariance with grey: whether it rises or falls along the edge from dark to light
    falls = 0.299 * c[:, 0] + 0.587 * c[:, 1] + 0.114 * c[:, 2] < 0
    v = np.where(falls, lo_at - hi_at, hi_at - lo_at)  # (3, m)
    c0 = np.where(falls, hi_at, lo_at)
    vv = np.maximum(v[0] * v[0] + v[1] * v[1] + v[2] * v[2], np.float32(1e-6))
    terms = (v[[0, 0, 0, 1, 1, 1, 2, 2, 2]] * v[[0, 1, 2, 0, 1, 2, 0, 1, 2]]) * c.reshape(9, -1)
    along = terms[0]
    for k in range(1, 9):  # summed in turn, as the terms' sum over (i, j) reads
        along = along + terms[k]
    along = along / vv
    edge = c[0, 0] + c[1, 1] + c[2, 2] - along <= line * line
    rel = f - c0
    s = np.clip((rel[0] * v[0] + rel[1] * v[1] + rel[2] * v[2]) / vv, 0.0, 1.0)
    r = np.abs(rel - s * v)
    res = np.maximum(np.maximum(r[0], r[1]), r[2])
    # no more than the distance to the nearest of the window's colours (a texture's colour off the line)
    dist = np.abs(win - f[:, :, None])
    near = np.maximum(np.maximum(dist[0], dist[1]), dist[2]).min(axis=1)
    new = np.minimum(res, near)
    sel = edge & (new > d_at) & (new >= floor)
    if spill > 0:
        sel &= new >= spill * big
    out = d.copy()
    out[ys[sel], xs[sel]] = new[sel]
    return out


_CENSUS_OFFSETS = [(-2, -2), (-2, 0), (-2, 2), (0, -2), (0, 2), (2, -2), (2, 0), (2, 2)]


_BITS = np.arange(len(_CENSUS_OFFSETS), dtype=np.uint8)[:, None, None]
_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], np.uint8)
"""Set bits of each byte value."""


def _census(grey: np.ndarray, deadband: float) -> tuple[np.ndarray, np.ndarray]:
    """The ternary census of `grey` (h, w): the sign of grey(x + d) - grey(x) for the 8 offsets at 2 px (edges
    replicated), 0 within `deadband`, packed as two (h, w) uint8 bit planes (bit k of the first: offset k's
    sign is +, of the second: -). Two signs differ exactly where one of the planes' bits does."""
    import cv2

    h, w = grey.shape
    pad = cv2.copyMakeBorder(np.ascontiguousarray(grey, np.float32), 2, 2, 2, 2, cv2.BORDER_REPLICATE)
    d = np.empty((len(_CENSUS_OFFSETS), h, w), np.float32)
    for k, (dy, dx) in enumerate(_CENSUS_OFFSETS):
        np.subtract(pad[2 + dy : 2 + dy + h, 2 + dx : 2 + dx + w], grey, out=d[k])
    more = np.bitwise_or.reduce((d > deadband).view(np.uint8) << _BITS, axis=0)
    less = np.bitwise_or.reduce((d < -deadband).view(np.uint8) << _BITS, axis=0)
    return more, less


def census_difference(frame: np.ndarray, plate: np.ndarray, deadband: float, shift_px: int = 1) -> np.ndarray:
    """(h, w) float32 in [0, 1]: the share of census signs that differ between frame and plate, at the
    plate's best shift within +-`shift_px` (a pixel of misregistration does not count as structure).

    frame, plate: (h, w, 3) float32 (plate normalised).
    """
    import cv2

    fm, fl = _census(_grey(frame), deadband)
    pm, pl = _census(_grey(plate), deadband)
    h, w = fm.shape
    s = shift_px
    pm = cv2.copyMakeBorder(pm, s, s, s, s, cv2.BORDER_REPLICATE)
    pl = cv2.copyMakeBorder(pl, s, s, s, s, cv2.BORDER_REPLICATE)
    best = np.full((h, w), len(_CENSUS_OFFSETS), np.uint8)
    for dy in range(-s, s + 1):
        for dx in range(-s, s + 1):
            sl = (slice(s + dy, s + dy + h), slice(s + dx, s + dx + w))
            np.minimum(best, cv2.LUT((pm[sl] ^ fm) | (pl[sl] ^ fl), _POPCOUNT), out=best)
    return best.astype(np.float32) / len(_CENSUS_OFFSETS)


def evidence(
    frame: np.ndarray, plate: np.ndarray, valid: np.ndarray, cfg: DetectConfig, gains: tuple | None = None
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Strong and weak foreground evidence (h, w) bool of a frame region against its plate.

    frame, plate: (h, w, 3) uint8 or float32 RGB; valid: (h, w) bool where the plate shows the scene;
    gains: (gain (3,), sigma) fitted beforehand (`fit_gain` over the whole frame's regions), else fitted
    here. Returns (strong, weak, info) with info = {"gain", "sigma", "agree_fraction", "background", "strong"}.
    """
    import cv2

    f = np.ascontiguousarray(frame, np.float32)
    p = np.ascontiguousarray(plate, np.float32)
    if gains is None:
        gain, sigma, agree = fit_gain(f, p, valid)
    else:
        gain, sigma = np.asarray(gains[0], float), float(gains[1])
        agree = np.zeros(valid.shape, bool)
    # the camera clips: a bright plate pixel under a higher exposure is white in the frame, not brighter
    # (the gain as a diagonal colour transform: each channel's product alone, exactly p * gain in float32,
    # at a sixth of numpy's cost over a short inner axis)
    q = np.minimum(cv2.transform(p, np.diag(gain.astype(np.float32))), np.float32(255.0))
    # a slight blur of both: the texture is resampled from photos, the frame is sharp and noisy
    f = cv2.GaussianBlur(f, (0, 0), 0.8)
    q = cv2.GaussianBlur(q, (0, 0), 0.8)
    d, lo, hi = _range_difference(f, q, cfg.tolerance_px)
    struct = census_difference(f, q, cfg.census_deadband)
    k = 2 * cfg.pool_px + 1
    scale = np.float32(max(sigma, cfg.noise_grey / 3.0))

    def pooled(b):
        # the majority of the window: more than half of its k * k pixels (a count, exact)
        return cv2.boxFilter(b.view(np.uint8), -1, (k, k), normalize=False) > (k * k) // 2

    def strong_weak(d):
        col = d / scale
        col[col * scale < cfg.noise_grey] = 0.0
        seed = (col > cfg.strong) & (struct > cfg.structure) | (col > cfg.very_strong)
        strong = pooled(seed) & valid
        weak = pooled((col > cfg.weak) & (struct > cfg.structure * 0.5) | (col > cfg.strong)) & valid
        return col, seed, strong, weak

    col, seed, strong, weak = strong_weak(d)
    if cfg.edge_span > 0 and strong.any():
        # beside a strong edge of the plate the range spans both sides, and a thing of a colour in between
        # matched it: there, within a few pixels of what the range found, the frame is compared with the
        # segment between them (where nothing was found it adds nothing: a thing is not all outline; a
        # pixel that is a seed already is one whatever more it differs by)
        r = cfg.tolerance_px + 1
        near = cv2.dilate(weak.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2))
        where = (near > 0) & ~seed
        d2 = edge_difference(
            f, q, d, cfg.tolerance_px, cfg.edge_span, cfg.edge_line, cfg.noise_grey, cfg.edge_spill, where, (lo, hi)
        )
        if d2 is not d:
            col, _, strong, weak = strong_weak(d2)
    # the plate explains the pixel: its colour in range and its structure the same
    background = ~pooled(~((col <= cfg.background_colour) & (struct <= cfg.background_structure))) | ~valid
    info = {
        "gain": gain,
        "sigma": sigma,
        "agree_fraction": float(agree.sum()) / max(int(valid.sum()), 1),
        "background": background,
        "strong": strong,
    }
    return strong, weak, info


def hysteresis(strong: np.ndarray, weak: np.ndarray, carried: np.ndarray | None = None) -> np.ndarray:
    """(h, w) bool: the connected regions of `weak | strong` that hold a `strong` pixel, or that overlap
    `carried` (last frame's foreground, already dilated; there the weak evidence alone holds)."""
    import cv2

    grow = (weak | strong).astype(np.uint8)
    n, labels = cv2.connectedComponents(grow, connectivity=8)
    if n <= 1:
        return np.zeros(strong.shape, bool)
    keep = np.zeros(n, bool)
    keep[labels[strong]] = True  # (marked at each pixel's label: no sort of the labels)
    if carried is not None:
        keep[labels[carried & (grow > 0)]] = True
    keep[0] = False
    return keep[labels]


def cleanup(mask: np.ndarray, cfg: DetectConfig, carried: np.ndarray | None = None) -> np.ndarray:
    """(h, w) bool: `mask` opened (thin lines go), closed, its holes filled, blobs below `min_area` (inside the
    region: below `min_interior_px`) dropped. With `born_at_border`, a blob inside the region must also
    overlap `carried` (last frame's foreground): a thing walks into the region, while a part of the scene
    the reconstruction missed is there from the start."""
    import cv2

    m = mask.astype(np.uint8)
    if cfg.open_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * cfg.open_px + 1,) * 2)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
    m = close_apart(m, cfg.close_px)
    # the blobs' areas and whether they touch the border from the labels alone (OpenCV's statistics cost
    # four times the labelling at a region's size)
    n, labels = cv2.connectedComponents(m, connectivity=8)
    area = np.bincount(labels.ravel(), minlength=n)[1:]
    min_px = cfg.min_area * m.size
    keep = np.zeros(n, bool)
    keep[1:] = area >= min_px
    if cfg.min_interior_px > 0:
        border = np.zeros(n, bool)
        for side in (labels[0], labels[-1], labels[:, 0], labels[:, -1]):
            border[side] = True
        border = border[1:]
        inside_ok = area >= cfg.min_interior_px
        if cfg.born_at_border:
            seen = np.zeros(n, bool)
            if carried is not None:
                seen[labels[carried & (m > 0)]] = True
            inside_ok &= seen[1:]
        keep[1:] &= border | inside_ok
    out = fill_holes(keep[labels].astype(np.uint8))
    return column_fill(out) if cfg.column_fill else out


def close_apart(mask: np.ndarray, close_px: int = 3) -> np.ndarray:
    """(h, w) uint8: `mask` (h, w) uint8 closed with a disc of radius `close_px`, each blob (8-connected) on
    its own, and closed with a vertical line of that length across blobs. The disc fills a thing's own
    notches and cracks; the line joins pieces of an upright thing one above the other (a band across it
    matched the wall behind), which the column fill then makes one. Two blobs beside each other, the scene
    showing between them through a gap of a few pixels, are two things and stay apart: closed together,
    their gap was filled, and the column fill then filled the gap's columns from one thing's top down to
    the other's bottom."""
    import cv2

    if close_px <= 0:
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * close_px + 1,) * 2)
    n, labels = cv2.connectedComponents(mask, connectivity=8)
    if n <= 2:  # one blob or none: the same as closing the whole mask
        return cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k)
    h, w = mask.shape
    # the line only bridges between pixels: beyond the region's border is not foreground (the default
    # border would extend every blob within `close_px` of the top or bottom row out to it)
    line = np.ones((2 * close_px + 1, 1), np.uint8)
    out = mask | cv2.morphologyEx(mask, cv2.MORPH_CLOSE, line, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    pad = 2 * close_px + 1  # the disc's dilation and then its erosion stay inside the box
    for i in range(1, n):
        x, y, bw, bh = cv2.boundingRect((labels == i).view(np.uint8))
        x0, y0, x1, y1 = max(x - pad, 0), max(y - pad, 0), min(x + bw + pad, w), min(y + bh + pad, h)
        blob = (labels[y0:y1, x0:x1] == i).astype(np.uint8)
        out[y0:y1, x0:x1] |= cv2.morphologyEx(blob, cv2.MORPH_CLOSE, k)
    return out


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """(h, w) bool: `mask` (h, w) bool or uint8 with its holes filled (background not 4-connected to the
    region's border)."""
    import cv2

    inv = (np.asarray(mask) == 0).astype(np.uint8)
    n, labels = cv2.connectedComponents(inv, connectivity=4)
    hole = np.ones(n, bool)
    for side in (labels[0], labels[-1], labels[:, 0], labels[:, -1]):
        hole[side] = False
    hole[0] = False
    return (inv == 0) | (hole[labels] & (inv > 0))


def column_fill(mask: np.ndarray) -> np.ndarray:
    """(h, w) bool: each blob of `mask` (h, w) bool made solid in every image column between its top and
    bottom pixel there. An upright thing (a person, a door leaf) covers each column it reaches in one run;
    where its colours match the wall behind it the comparison leaves a notch from the side (the hole fill
    only closes holes that do not reach the region's border), which this closes. The gap between a
    person's legs stays open: it is below the body's lowest pixel in those columns."""
    import cv2

    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return mask
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    key = labels[ys, xs].astype(np.int64) * w + xs  # one run per blob and column
    top = np.full(n * w, h, np.int64)
    bottom = np.full(n * w, -1, np.int64)
    np.minimum.at(top, key, ys)
    np.maximum.at(bottom, key, ys)
    k = np.flatnonzero(bottom >= 0)
    # +1 where a run starts, -1 below its end (counted, not added at: numpy's ufunc.at is slow)
    size = (h + 1) * w
    runs = np.bincount(top[k] * w + k % w, minlength=size) - np.bincount((bottom[k] + 1) * w + k % w, minlength=size)
    return np.cumsum(runs.reshape(h + 1, w), axis=0, dtype=np.int32)[:h] > 0  # (int32: not widened to int64)


def gap_fill(mask: np.ndarray, previous: np.ndarray, top: bool = False) -> np.ndarray:
    """(h, w) bool: `mask` (h, w) bool with the pixels of `previous` (h, w) bool (last frame's foreground,
    carried to this frame) that have a `mask` pixel above and below them in their column added. Where an
    upright thing was, and still is above and below, a gap across it is the comparison failing (its
    colours match the scene behind it for a frame), not the thing moving. Along rows it is not done: the
    gap between a walker's legs has a leg on each side and was covered when they crossed.

    top: the region's top row also counts as above, for a blob of `mask` that reaches that row somewhere
    (the thing goes on above the region): in a column of that blob where `previous` ran without a break
    from the top row down to the blob, those pixels are added where their run along the row ends at `mask`
    or at the region's border on both sides. A thing standing above the region loses its top to camouflage
    in a notch open to the top (and to its side at a corner), which last frame's foreground closes; a thing
    that left a column, ducked below the top, or leans and walked out of the strip beside its side, is not
    held there.
    """
    above = np.logical_or.accumulate(mask, axis=0)
    below = np.logical_or.accumulate(mask[::-1], axis=0)[::-1]
    out = mask | (previous & above & below)
    if top and mask[0].any() and previous[0].any():
        h = mask.shape[0]
        first = np.argmax(mask, axis=0)  # today's topmost pixel in each column (0 where none: nothing to add)
        # in each column, the rows from the top down to today's topmost pixel all foreground last frame
        unbroken = np.logical_and.accumulate(previous | mask, axis=0)
        run = np.where(unbroken[-1], h, np.argmin(unbroken, axis=0))
        cols = np.flatnonzero((first > 0) & (run >= first))
        if len(cols) == 0:  # the usual frame: nothing to close (the blobs are only labelled when there is)
            return out
        import cv2

        _, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
        reach = np.zeros(labels.max() + 1, bool)
        reach[labels[0][mask[0]]] = True
        reach[0] = False
        ok = np.zeros(mask.shape[1], bool)
        ok[cols] = reach[labels[first[cols], cols]]
        add = ok[None, :] & (np.arange(h)[:, None] < first[None, :])
        if add.any():
            out |= _closed_along_rows(add, mask, (labels, first))
    return out


def side_fill(
    mask: np.ndarray, background: np.ndarray, valid: np.ndarray, step_px: int, explained: float
) -> np.ndarray:
    """(h, w) bool: `mask` (h, w) bool with the notches cut into the sides of its blobs that reach the region's
    top row closed. An upright thing standing above the region keeps its outline up to the top; where its
    colours match the wall behind it, the comparison cuts a notch into its side, open to the top, which the
    column fill cannot close (the notch holds no foreground above it) and which last frame's foreground
    does not cover when the camouflage lasts two frames. Such a notch shows as a step inward of the
    outline, going up, of at least `step_px` pixels (a leaning thing's outline moves a pixel a row): the
    rows above are filled from the outline below the step to the blob. Kept only where the plate explains
    (background (h, w) bool: `evidence`'s) at most `explained` of the pixels added where it shows the scene
    (valid (h, w) bool): beside a head, or where a thing left, the wall shows as it was reconstructed; a
    camouflaged thing differs from it, below the colour thresholds but not by nothing."""
    if step_px <= 0 or not mask[0].any():
        return mask
    import cv2

    _, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    out = mask.copy()
    for b in np.unique(labels[0][mask[0]]):
        blob = labels == b
        for flip in (False, True):
            add = _side_add(blob[:, ::-1] if flip else blob, step_px)
            if add is None:
                continue
            add = (add[:, ::-1] if flip else add) & ~mask
            n = int((add & valid).sum())
            if n and int((add & valid & background).sum()) <= explained * n:
                out |= add
    return out


def _side_add(blob: np.ndarray, step_px: int) -> np.ndarray | None:
    """(h, w) bool: for one blob (h, w) bool, the pixels between its left outline and the outline's column
    below its lowest inward step of >= `step_px` (going up), in the rows above that step up to the first
    row that reaches that column; None where its outline has no such step."""
    h, w = blob.shape
    has = blob.any(axis=1)
    left = np.where(has, np.argmax(blob, axis=1), w)
    steps = np.flatnonzero(has[1:] & (left[:-1] - left[1:] >= step_px))
    if len(steps) == 0:
        return None
    y = int(steps.max())  # the lowest step: row y steps inward from row y + 1
    xb = int(left[y + 1])
    run = np.logical_and.accumulate((left[: y + 1] > xb)[::-1])[::-1]  # from row y up, while inside
    cols = np.arange(w)[None, :]
    add = np.zeros_like(blob)
    add[: y + 1] = run[:, None] & (cols >= xb) & (cols < left[: y + 1, None])
    return add


def _closed_along_rows(
    add: np.ndarray, mask: np.ndarray, apart: tuple[np.ndarray, np.ndarray] | None = None
) -> np.ndarray:
    """(h, w) bool: the pixels of `add` (h, w) bool whose run along their row ends, on each side, at a `mask`
    (h, w) bool pixel or at the region's border (not at the scene): a notch in a thing, not the strip beside
    a leaning thing's side that it walked out of.

    apart: (labels (h, w) int, the blobs of `mask`; first (w,) int, the row below each column's `add`). A run
    that ends at two different blobs that both reach down to that row in its end columns is not a notch: two
    things stand beside each other there and the scene shows between them (last frame they were found as
    one blob, the gap between them closed). A blob that ends higher up is a piece of the same thing that
    camouflage cut off."""
    h, w = add.shape
    idx = np.broadcast_to(np.arange(w), (h, w))
    left = np.maximum.accumulate(np.where(add, -1, idx), axis=1)  # the nearest pixel not in `add` on the left
    right = np.minimum.accumulate(np.where(add, w, idx)[:, ::-1], axis=1)[:, ::-1]  # ... on the right
    rows = np.arange(h)[:, None]
    lc, rc = np.maximum(left, 0), np.minimum(right, w - 1)
    left_ok = (left < 0) | mask[rows, lc]
    right_ok = (right >= w) | mask[rows, rc]
    ok = add & left_ok & right_ok
    if apart is not None and ok.any():
        labels, first = apart
        ys, xs = np.nonzero(labels)
        bottom = np.full(int(labels.max()) + 1, -1, np.int64)
        np.maximum.at(bottom, labels[ys, xs], ys)
        la, lb = labels[rows, lc], labels[rows, rc]
        # the shallower of the run's two end columns: how far down the gap goes between the blobs
        need = np.minimum(first[np.minimum(left + 1, w - 1)], first[np.maximum(right - 1, 0)]) - 1
        beside = (left >= 0) & (right < w) & (la != lb) & (bottom[la] >= need) & (bottom[lb] >= need)
        ok &= ~beside
    return ok


def mover_shift(before: np.ndarray, now: np.ndarray, mask: np.ndarray, search: int) -> tuple[int, int] | None:
    """(dx, dy) pixels that the pixels `mask` (h, w) bool of grey image `before` (h, w) float32 moved by
    in `now` (h, w) float32: the least sum of squared differences of those pixels over shifts within
    +-`search`; None when too few pixels or the window leaves the image."""
    import cv2

    ys, xs = np.nonzero(mask)
    if len(ys) < 20:
        return None
    h, w = mask.shape
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    sy0, sy1, sx0, sx1 = max(y0 - search, 0), min(y1 + search, h), max(x0 - search, 0), min(x1 + search, w)
    img = np.ascontiguousarray(now[sy0:sy1, sx0:sx1], np.float32)
    tmpl = np.ascontiguousarray(before[y0:y1, x0:x1], np.float32)
    if img.shape[0] <= tmpl.shape[0] and img.shape[1] <= tmpl.shape[1]:
        return None
    res = cv2.matchTemplate(img, tmpl, cv2.TM_SQDIFF, mask=mask[y0:y1, x0:x1].astype(np.float32))
    _, _, loc, _ = cv2.minMaxLoc(np.nan_to_num(res, nan=np.inf, posinf=np.finfo(np.float32).max))
    return int(sx0 + loc[0] - x0), int(sy0 + loc[1] - y0)


def _shifted(mask: np.ndarray, d: tuple[int, int]) -> np.ndarray:
    """(h, w) bool `mask` moved by d = (dx, dy) whole pixels, what comes in empty."""
    h, w = mask.shape
    dx, dy = d
    out = np.zeros_like(mask)
    out[max(dy, 0) : h + min(dy, 0), max(dx, 0) : w + min(dx, 0)] = mask[
        max(-dy, 0) : h + min(-dy, 0), max(-dx, 0) : w + min(-dx, 0)
    ]
    return out


class MoverDetector:
    """Foreground of image regions per frame, with the state carried along the video (module doc)."""

    fit_pixels = 1_500
    """At most about this many pixels (a regular subsample of the regions') fit a frame's gain (3 unknowns;
    the fit's medians cost more than the rest of the comparison at 4k)."""

    def __init__(self, cfg: DetectConfig = DetectConfig()):
        self.cfg = cfg
        self.gain: np.ndarray | None = None
        self.sigma = 8.0

    def fit(
        self,
        frames: list[np.ndarray],
        plates: list[np.ndarray],
        valids: list[np.ndarray],
        excluded: list[np.ndarray | None] | None = None,
    ) -> tuple:
        """One gain for the frame (one exposure), over all its regions: (gain (3,), sigma, agree fraction).

        frames, plates: (h_i, w_i, 3) per region; valids: (h_i, w_i) bool; excluded: (h_i, w_i) bool or None
        per region, pixels the fit must not use (last frame's foreground, carried: a thing found there is
        not the scene, and where it covers much of the view and its colours lie near the plate's, the fit
        follows it frame by frame). Started from the last frame's gain when that fit was trustworthy (a third
        of the valid pixels, excluded ones counted, agreed).
        """
        v = np.concatenate([x.reshape(-1) for x in valids])
        step = max(1, len(v) // self.fit_pixels)  # a regular subsample: the gain has 3 unknowns
        # subsampled before the conversion to float: the regions' other pixels are never read
        f = np.concatenate([np.asarray(x).reshape(-1, 3) for x in frames])[::step, None].astype(np.float32)
        p = np.concatenate([np.asarray(x).reshape(-1, 3) for x in plates])[::step, None].astype(np.float32)
        v = v[::step, None]
        use = v
        if excluded is not None and any(e is not None and e.any() for e in excluded):
            e = np.concatenate(
                [
                    (np.zeros(x.size, bool) if e is None else e.reshape(-1))
                    for x, e in zip(valids, excluded, strict=True)
                ]
            )
            use = v & ~e[::step, None]
        gain, sigma, agree = fit_gain(f, p, use, self.gain)
        frac = float(agree.sum()) / max(int(v.sum()), 1)
        if frac > 0.3:
            self.gain, self.sigma = gain, sigma
        elif self.gain is not None:  # too few agree (a mover covers the view): keep the last exposure
            gain, sigma = self.gain, self.sigma
        return gain, sigma, frac

    def detect(
        self,
        frame: np.ndarray,
        plate: np.ndarray,
        valid: np.ndarray,
        previous: np.ndarray | None = None,
        gains: tuple | None = None,
        previous_frame: np.ndarray | None = None,
    ) -> tuple[np.ndarray, dict]:
        """Foreground (h, w) bool of `frame` (h, w, 3) against `plate` (h, w, 3) where `valid` (h, w) bool.

        previous: (h, w) bool, last frame's foreground over the same pixels (None: none); gains: (gain,
        sigma) of `fit` (None: fitted on this region alone); previous_frame: (h, w, 3) last frame's pixels
        there (`hold_search_px`). Returns the mask and the evidence info.
        """
        import cv2

        strong, weak, info = evidence(frame, plate, valid, self.cfg, gains)
        carried = None
        if previous is not None and previous.any():
            k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * self.cfg.carry_px + 1,) * 2)
            prev8 = previous.astype(np.uint8)
            carried = cv2.dilate(prev8, k) > 0
            if self.cfg.hold_px >= 0:
                # hysteresis in time: last frame's foreground (its core: the edges are today's) stays unless
                # the plate explains the pixel; a mover whose texture resembles the wall behind it shows
                # a resemblance that moves along it, not a hole that stays
                kh = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * self.cfg.hold_px + 1,) * 2)
                core = cv2.erode(prev8, kh) > 0 if self.cfg.hold_px > 0 else previous
                if self.cfg.hold_search_px > 0 and previous_frame is not None:
                    d = mover_shift(
                        _grey(np.asarray(previous_frame, np.float32)),
                        _grey(np.asarray(frame, np.float32)),
                        previous,
                        self.cfg.hold_search_px,
                    )
                    core = _shifted(core, d) if d is not None else np.zeros_like(core)
                weak = weak | (core & ~info["background"])
        mask = cleanup(hysteresis(strong, weak, carried), self.cfg, carried)
        filled = mask
        if self.cfg.gap_fill and previous is not None and previous.any() and mask.any():
            mask = gap_fill(mask, previous, self.cfg.gap_fill_top)
        if self.cfg.side_step_px > 0 and mask.any():
            mask = side_fill(mask, info["background"], valid, self.cfg.side_step_px, self.cfg.side_explained)
        if self.cfg.refill_holes and mask is not filled and (mask ^ filled).any():
            # the fills' additions can close a notch's mouth (the top fill holds its top rows, a camouflaged
            # box's middle is left open below them): what they enclose is the thing too
            mask = fill_holes(mask)
        return mask, info
