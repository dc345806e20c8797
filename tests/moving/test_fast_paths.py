"""The moving pass's fast paths give the plain computation's bits: the comparison (`evidence`, `edge_difference`,
`range_difference`), the exposure fit (`fit_gain`) and the contact's helpers, on random regions. The plain
versions below are the straightforward numpy / OpenCV code the fast paths replaced (one channel, one column
at a time); the composite's mattes and frames must not change by a bit when only the cost does."""

import cv2
import numpy as np

from occlusar.moving import depth as depth_mod
from occlusar.moving.detect import (
    DetectConfig,
    MoverDetector,
    census_difference,
    cleanup,
    column_fill,
    edge_difference,
    evidence,
    fit_gain,
    hysteresis,
    range_difference,
)
from occlusar.moving.medians import median_last


def _plain__median0(x: np.ndarray) -> np.ndarray:
    n = len(x)
    k = n // 2
    if n % 2:
        return np.partition(x, k, axis=0)[k]
    part = np.partition(x, [k - 1, k], axis=0)
    return (part[k - 1] + part[k]) / 2.0


def _plain__cmax(x: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(x[:, 0], x[:, 1]), x[:, 2])


def _plain__cmin(x: np.ndarray) -> np.ndarray:
    return np.minimum(np.minimum(x[:, 0], x[:, 1]), x[:, 2])


def _plain_fit_gain(
    frame: np.ndarray, plate: np.ndarray, valid: np.ndarray, start: np.ndarray | None = None, iterations: int = 3
) -> tuple[np.ndarray, float, np.ndarray]:
    f = frame[valid].astype(np.float64)
    p = plate[valid].astype(np.float64)
    ok = (_plain__cmax(f) < 250) & (_plain__cmin(f) > 3) & (_plain__cmax(p) < 252) & (_plain__cmin(p) > 8)
    agree = np.zeros(valid.shape, bool)
    failed = (np.ones(3) if start is None else np.asarray(start, float), 8.0, agree)
    if ok.sum() < 50:
        return failed
    f, p = (f[ok], p[ok])
    gain = np.asarray(start, float).copy() if start is not None else _plain__median0(f / p)
    sigma = 8.0
    inl = None
    for _ in range(iterations):
        r = f - gain * p
        mad = _plain__median0(np.abs(r - _plain__median0(r))) * 1.4826
        sigma = float(max(np.max(mad), 1.0))
        cand = _plain__cmax(np.abs(r)) < min(max(3.0 * sigma, 12.0), 30.0)
        if cand.sum() < 30:
            break
        inl = cand
        gain = (f[inl] * p[inl]).sum(0) / np.maximum((p[inl] ** 2).sum(0), 1e-09)
    if inl is None:
        return failed
    gain = np.clip(gain, 0.3, 3.0)
    r = f[inl] - gain * p[inl]
    sigma = float(max(np.max(_plain__median0(np.abs(r - _plain__median0(r))) * 1.4826), 1.0))
    idx = np.flatnonzero(valid.ravel())[ok]
    agree.ravel()[idx[inl]] = True
    return (gain, sigma, agree)


def _plain_range_difference(frame: np.ndarray, plate: np.ndarray, tolerance_px: int) -> np.ndarray:
    import cv2

    k = np.ones((2 * tolerance_px + 1,) * 2, np.uint8)
    lo, hi = (cv2.erode(plate, k), cv2.dilate(plate, k))
    d = cv2.max(cv2.subtract(lo, frame), cv2.subtract(frame, hi))
    d = cv2.reduce(np.ascontiguousarray(d).reshape(-1, d.shape[-1]), 1, cv2.REDUCE_MAX).reshape(d.shape[:2])
    return np.maximum(d, 0.0).astype(np.float32)


def _plain_edge_difference(
    frame: np.ndarray,
    plate: np.ndarray,
    d: np.ndarray,
    tolerance_px: int,
    span: float,
    line: float,
    floor: float = 0.0,
    spill: float = 0.0,
    where: np.ndarray | None = None,
) -> np.ndarray:
    import cv2

    t = tolerance_px
    n = 2 * t + 1
    k = np.ones((n, n), np.uint8)
    lo, hi = (cv2.erode(plate, k), cv2.dilate(plate, k))
    frame = np.ascontiguousarray(frame, np.float32)
    wide = cv2.reduce((hi - lo).reshape(-1, 3), 1, cv2.REDUCE_MAX).reshape(d.shape)
    near0 = cv2.reduce(cv2.absdiff(frame, plate).reshape(-1, 3), 1, cv2.REDUCE_MAX).reshape(d.shape)
    cand = (wide > span) & (near0 >= floor) & (near0 > d)
    if where is not None:
        cand &= where
    if spill > 0:
        big = cv2.dilate(d, np.ones((3, 3), np.uint8))
        cand &= near0 >= spill * big
    ys, xs = np.nonzero(cand)
    if len(ys) == 0:
        return d
    h, w = d.shape
    pad = cv2.copyMakeBorder(np.ascontiguousarray(plate, np.float32), t, t, t, t, cv2.BORDER_REPLICATE)
    wp = w + 2 * t
    at = (ys * wp + xs)[:, None] + (np.arange(n)[:, None] * wp + np.arange(n)[None, :]).reshape(1, -1)
    win = [x.reshape(-1)[at] for x in cv2.split(pad)]
    f = [x[ys, xs] for x in cv2.split(frame)]
    mean = [x.mean(axis=1) for x in win]
    c = {}
    for i, j in ((0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (2, 0)):
        c[i, j] = c[j, i] = (win[i] * win[j]).mean(axis=1) - mean[i] * mean[j]
    grey = (0.299, 0.587, 0.114)
    v, c0 = ([], [])
    for i in range(3):
        falls = grey[0] * c[i, 0] + grey[1] * c[i, 1] + grey[2] * c[i, 2] < 0
        lo_i, hi_i = (lo[ys, xs, i], hi[ys, xs, i])
        v.append(np.where(falls, lo_i - hi_i, hi_i - lo_i))
        c0.append(np.where(falls, hi_i, lo_i))
    vv = np.maximum(v[0] * v[0] + v[1] * v[1] + v[2] * v[2], np.float32(1e-06))
    along = sum(v[i] * v[j] * c[i, j] for i in range(3) for j in range(3)) / vv
    edge = c[0, 0] + c[1, 1] + c[2, 2] - along <= line * line
    rel = [f[i] - c0[i] for i in range(3)]
    s = np.clip((rel[0] * v[0] + rel[1] * v[1] + rel[2] * v[2]) / vv, 0.0, 1.0)
    res = np.maximum(np.maximum(np.abs(rel[0] - s * v[0]), np.abs(rel[1] - s * v[1])), np.abs(rel[2] - s * v[2]))
    near = np.maximum(
        np.maximum(np.abs(win[0] - f[0][:, None]), np.abs(win[1] - f[1][:, None])), np.abs(win[2] - f[2][:, None])
    ).min(axis=1)
    new = np.minimum(res, near)
    sel = edge & (new > d[ys, xs]) & (new >= floor)
    if spill > 0:
        sel &= new >= spill * big[ys, xs]
    out = d.copy()
    out[ys[sel], xs[sel]] = new[sel]
    return out


def _plain_evidence(
    frame: np.ndarray, plate: np.ndarray, valid: np.ndarray, cfg: DetectConfig, gains: tuple | None = None
) -> tuple[np.ndarray, np.ndarray, dict]:
    import cv2

    f = np.ascontiguousarray(frame, np.float32)
    p = np.ascontiguousarray(plate, np.float32)
    if gains is None:
        gain, sigma, agree = _plain_fit_gain(f, p, valid)
    else:
        gain, sigma = (np.asarray(gains[0], float), float(gains[1]))
        agree = np.zeros(valid.shape, bool)
    q = np.minimum(p * gain.astype(np.float32), 255.0).astype(np.float32)
    f = cv2.GaussianBlur(f, (0, 0), 0.8)
    q = cv2.GaussianBlur(q, (0, 0), 0.8)
    d = _plain_range_difference(f, q, cfg.tolerance_px)
    struct = census_difference(f, q, cfg.census_deadband)
    k = 2 * cfg.pool_px + 1
    scale = np.float32(max(sigma, cfg.noise_grey / 3.0))

    def pooled(b):
        return cv2.blur(b.astype(np.float32), (k, k)) > 0.5

    def strong_weak(d):
        col = d / scale
        col[col * scale < cfg.noise_grey] = 0.0
        seed = (col > cfg.strong) & (struct > cfg.structure) | (col > cfg.very_strong)
        strong = pooled(seed) & valid
        weak = pooled((col > cfg.weak) & (struct > cfg.structure * 0.5) | (col > cfg.strong)) & valid
        return (col, seed, strong, weak)

    col, seed, strong, weak = strong_weak(d)
    if cfg.edge_span > 0 and strong.any():
        r = cfg.tolerance_px + 1
        near = cv2.dilate(weak.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2))
        where = (near > 0) & ~seed
        d2 = _plain_edge_difference(
            f, q, d, cfg.tolerance_px, cfg.edge_span, cfg.edge_line, cfg.noise_grey, cfg.edge_spill, where
        )
        if d2 is not d:
            col, _, strong, weak = strong_weak(d2)
    background = ~pooled(~((col <= cfg.background_colour) & (struct <= cfg.background_structure))) | ~valid
    info = {
        "gain": gain,
        "sigma": sigma,
        "agree_fraction": float(agree.sum()) / max(int(valid.sum()), 1),
        "background": background,
        "strong": strong,
    }
    return (strong, weak, info)


def _plain_hysteresis(strong: np.ndarray, weak: np.ndarray, carried: np.ndarray | None = None) -> np.ndarray:
    import cv2

    grow = (weak | strong).astype(np.uint8)
    n, labels = cv2.connectedComponents(grow, connectivity=8)
    if n <= 1:
        return np.zeros(strong.shape, bool)
    keep = np.zeros(n, bool)
    keep[np.unique(labels[strong])] = True
    if carried is not None:
        keep[np.unique(labels[carried & (grow > 0)])] = True
    keep[0] = False
    return keep[labels]


def _plain_cleanup(mask: np.ndarray, cfg: DetectConfig, carried: np.ndarray | None = None) -> np.ndarray:
    import cv2

    m = mask.astype(np.uint8)
    if cfg.open_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * cfg.open_px + 1,) * 2)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
    m = _plain_close_apart(m, cfg.close_px)
    n, labels, st, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    min_px = cfg.min_area * m.size
    keep = np.zeros(n, bool)
    keep[1:] = st[1:, cv2.CC_STAT_AREA] >= min_px
    if cfg.min_interior_px > 0:
        x, y, w, h = (st[1:, k] for k in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
        border = (x == 0) | (y == 0) | (x + w == m.shape[1]) | (y + h == m.shape[0])
        inside_ok = st[1:, cv2.CC_STAT_AREA] >= cfg.min_interior_px
        if cfg.born_at_border:
            seen = np.zeros(n, bool)
            if carried is not None:
                seen[np.unique(labels[carried & (m > 0)])] = True
            inside_ok &= seen[1:]
        keep[1:] &= border | inside_ok
    out = _plain_fill_holes(keep[labels].astype(np.uint8))
    return _plain_column_fill(out) if cfg.column_fill else out


def _plain_close_apart(mask: np.ndarray, close_px: int = 3) -> np.ndarray:
    import cv2

    if close_px <= 0:
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * close_px + 1,) * 2)
    n, labels, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 2:
        return cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k)
    h, w = mask.shape
    line = np.ones((2 * close_px + 1, 1), np.uint8)
    out = mask | cv2.morphologyEx(mask, cv2.MORPH_CLOSE, line, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    pad = 2 * close_px + 1
    for i in range(1, n):
        x, y, bw, bh = (
            int(st[i, c]) for c in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT)
        )
        x0, y0, x1, y1 = (max(x - pad, 0), max(y - pad, 0), min(x + bw + pad, w), min(y + bh + pad, h))
        blob = (labels[y0:y1, x0:x1] == i).astype(np.uint8)
        out[y0:y1, x0:x1] |= cv2.morphologyEx(blob, cv2.MORPH_CLOSE, k)
    return out


def _plain_fill_holes(mask: np.ndarray) -> np.ndarray:
    import cv2

    inv = (np.asarray(mask) == 0).astype(np.uint8)
    n, labels = cv2.connectedComponents(inv, connectivity=4)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    hole = np.ones(n, bool)
    hole[border] = False
    hole[0] = False
    return (inv == 0) | hole[labels] & (inv > 0)


def _plain_column_fill(mask: np.ndarray) -> np.ndarray:
    import cv2

    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return mask
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    key = labels[ys, xs].astype(np.int64) * w + xs
    top = np.full(n * w, h, np.int64)
    bottom = np.full(n * w, -1, np.int64)
    np.minimum.at(top, key, ys)
    np.maximum.at(bottom, key, ys)
    k = np.flatnonzero(bottom >= 0)
    runs = np.zeros((h + 1, w), np.int32)
    np.add.at(runs, (top[k], k % w), 1)
    np.add.at(runs, (bottom[k] + 1, k % w), -1)
    return np.cumsum(runs, axis=0)[:h] > 0


def _plain_column_groups(ys, xs, jump):
    x0 = xs.min()
    cols = xs - x0
    bottom = np.full(cols.max() + 1, -1, np.int64)
    np.maximum.at(bottom, cols, ys)
    present = bottom >= 0
    step = np.ones(len(bottom), bool)
    step[1:] = ~present[:-1] | (np.abs(np.diff(bottom)) > jump)
    run = np.cumsum(step) - 1
    order = np.argsort(run[cols], kind="stable")
    starts = np.searchsorted(run[cols][order], np.unique(run[cols]))
    return np.split(order, starts[1:])


def _region(seed, h=None, w=None):
    """A random region: a textured plate with a few sharp edges between flat surfaces, the frame the plate
    under an exposure change, shifted by a pixel or two, noisy, with a few things of random colours in it."""
    rng = np.random.default_rng(seed)
    h = h or int(rng.integers(40, 140))
    w = w or int(rng.integers(30, 90))
    plate = np.zeros((h, w, 3), np.float32)
    for k in (3, 6, 12):
        plate += cv2.resize(rng.normal(0, 1, (k, k, 3)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    plate = 120 + float(rng.uniform(5, 30)) * plate
    for _ in range(int(rng.integers(1, 4))):  # flat surfaces meeting along an edge
        x = int(rng.integers(0, w))
        plate[:, x:] = 0.3 * plate[:, x:] + rng.uniform(20, 230, 3).astype(np.float32)
    plate = cv2.GaussianBlur(np.clip(plate, 0, 255).astype(np.float32), (0, 0), 0.8)
    gain = rng.uniform(0.8, 1.25, 3).astype(np.float32)
    frame = np.roll(plate, tuple(rng.integers(-2, 3, 2)), axis=(0, 1)) * gain
    frame += rng.normal(0, float(rng.uniform(1, 4)), frame.shape).astype(np.float32)
    for _ in range(int(rng.integers(0, 4))):  # things: flat or textured, colours between the sides or not
        y0, x0 = int(rng.integers(0, h - 5)), int(rng.integers(0, w - 5))
        y1, x1 = int(rng.integers(y0 + 4, h + 1)), int(rng.integers(x0 + 4, w + 1))
        frame[y0:y1, x0:x1] = rng.uniform(20, 235, 3) + rng.normal(0, float(rng.uniform(0, 20)), (y1 - y0, x1 - x0, 3))
    valid = np.ones((h, w), bool)
    valid[: int(rng.integers(0, 4))] = False
    return np.clip(frame, 0, 255).astype(np.uint8), np.clip(plate, 0, 255).astype(np.uint8), valid


def test_evidence_gives_the_plain_computations_bits_on_random_regions():
    cfg = DetectConfig()
    raised = 0
    for seed in range(40):
        frame, plate, valid = _region(seed)
        for gains in (None, (np.array([1.1, 0.95, 1.02]), 3.5)):
            want = _plain_evidence(frame, plate, valid, cfg, gains)
            got = evidence(frame, plate, valid, cfg, gains)
            for a, b in zip(want[:2], got[:2]):
                assert a.dtype == b.dtype and np.array_equal(a, b)
            for key in ("background", "strong", "gain"):
                assert np.array_equal(want[2][key], got[2][key])
            assert want[2]["sigma"] == got[2]["sigma"] and want[2]["agree_fraction"] == got[2]["agree_fraction"]
            raised += int(want[0].any())
    assert raised > 10  # the edge pass ran on many of them


def test_edge_and_range_differences_give_the_plain_computations_bits():
    changed = 0
    for seed in range(40):
        frame, plate, _ = _region(seed)
        f = cv2.GaussianBlur(frame.astype(np.float32), (0, 0), 0.8)
        q = cv2.GaussianBlur(plate.astype(np.float32), (0, 0), 0.8)
        d = range_difference(f, q, 2)
        assert np.array_equal(d, _plain_range_difference(f, q, 2))
        k = np.ones((5, 5), np.uint8)
        window = (cv2.erode(q, k), cv2.dilate(q, k))
        where = np.random.default_rng(seed).random(d.shape) < 0.5
        for kw in ({}, {"where": where}, {"spill": 0.5, "where": where}, {"spill": 0.5}):
            want = _plain_edge_difference(f, q, d, 2, 30.0, 8.0, 10.0, **kw)
            for win in (None, window):
                got = edge_difference(f, q, d, 2, 30.0, 8.0, 10.0, window=win, **kw)
                assert got.dtype == want.dtype and np.array_equal(got, want)
            changed += int((want != d).any())
    assert changed > 20


def test_fit_gain_and_the_detectors_fit_give_the_plain_computations_bits():
    for seed in range(30):
        frame, plate, valid = _region(seed, 60, 50)
        f, p = frame.astype(np.float32), plate.astype(np.float32)
        for start in (None, np.array([1.05, 0.9, 1.1])):
            want = _plain_fit_gain(f, p, valid, start)
            got = fit_gain(f, p, valid, start)
            assert np.array_equal(want[0], got[0]) and want[1] == got[1] and np.array_equal(want[2], got[2])
    det = MoverDetector()
    frame, plate, valid = _region(3, 80, 60)
    gain, sigma, frac = det.fit([frame], [plate], [valid])
    assert frac > 0.3 and np.array_equal(det.gain, gain)


def test_the_contacts_helpers_give_the_plain_computations_values():
    rng = np.random.default_rng(0)
    for n in (1, 2, 7, 8, 101):
        P = rng.normal(0, 3, (n, 3))
        assert np.array_equal(median_last(np.ascontiguousarray(P.T)), np.median(P, axis=0))  # the contact's
    for seed in range(20):
        r = np.random.default_rng(seed)
        m = r.random((40, 30)) < 0.3
        m[r.integers(0, 40) :, r.integers(0, 30)] = True
        ys, xs = np.nonzero(m)
        for jump in (0.0, 2.0, 8.0):
            want = _plain_column_groups(ys, xs, jump)
            got = depth_mod.column_groups(ys, xs, jump)
            assert len(want) == len(got) and all(np.array_equal(a, b) for a, b in zip(want, got))


def test_the_cleanup_gives_the_plain_computations_bits_on_random_masks():
    # blobs of random sizes, some touching the border, some inside, cracks, holes, several per region
    cfgs = (DetectConfig(), DetectConfig(min_interior_px=40), DetectConfig(min_interior_px=40, born_at_border=False))
    for seed in range(60):
        rng = np.random.default_rng(seed)
        h, w = int(rng.integers(30, 140)), int(rng.integers(30, 90))
        m = np.zeros((h, w), bool)
        for _ in range(int(rng.integers(1, 6))):
            y0, x0 = int(rng.integers(-5, h)), int(rng.integers(-5, w))
            m[max(y0, 0) : y0 + int(rng.integers(3, 40)), max(x0, 0) : x0 + int(rng.integers(3, 25))] = True
        m &= rng.random((h, w)) > 0.08  # speckle: holes and cracks
        carried = np.zeros((h, w), bool)
        carried[: h // 2] = rng.random() < 0.5
        strong = m & (rng.random((h, w)) > 0.97)
        assert np.array_equal(hysteresis(strong, m, carried), _plain_hysteresis(strong, m, carried))
        assert np.array_equal(column_fill(m), _plain_column_fill(m))
        for cfg in cfgs:
            assert np.array_equal(cleanup(m, cfg, carried), _plain_cleanup(m, cfg, carried))
