"""SIFT on video frames in COLMAP's descriptor form, and descriptor matching against the tracking map."""

from __future__ import annotations

import numpy as np

from ..camera import colmap_from_opencv_px, opencv_from_colmap_px
from ..thread_names import name_native

_SIFT = {}
_AHEAD: dict = {}
"""(n_features, max_side) -> Future of (gray (H, W) uint8, xy, desc): one frame's SIFT detected ahead
(`detect_sift_ahead`), taken by the next `detect_sift` with those settings, if of an equal frame."""


def _sift(n_features: int):
    import cv2

    if n_features not in _SIFT:
        # Without precise upscaling, OpenCV's upsampled first octave puts keypoints (+0.25, +0.25) px off, which
        # the pose inherits as a constant shift of the virtual layer.
        _SIFT[n_features] = cv2.SIFT_create(nfeatures=n_features, enable_precise_upscale=True)
    return _SIFT[n_features]


def rootsift_u8(desc: np.ndarray) -> np.ndarray:
    """OpenCV SIFT descriptors (N, 128) float -> COLMAP's form: L1-normalised, square root, x512, uint8."""
    d = np.asarray(desc, np.float32)
    d = np.sqrt(d / np.maximum(d.sum(1, keepdims=True), 1e-12))
    return np.clip(np.round(512.0 * d), 0, 255).astype(np.uint8)


def to_gray(img: np.ndarray) -> np.ndarray:
    """uint8 gray (H, W) from RGB (H, W, 3) or gray."""
    import cv2

    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


def detect_sift(img: np.ndarray, n_features: int = 2000, max_side: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """SIFT keypoints and descriptors of an image, detected at most `max_side` pixels wide.

    Returns xy (N, 2) float64 in the full image's pixels, COLMAP convention (top-left pixel centre = 0.5),
    and desc (N, 128) uint8 RootSIFT as stored in COLMAP's database.
    """
    gray = to_gray(img)
    ahead = _AHEAD.pop((n_features, max_side), None) if _AHEAD else None
    if ahead is not None:
        try:
            g, xy, desc = ahead.result()
        except Exception:  # the frame could not be read there: detected here, as without it
            g = None
        if g is not None and g.shape == gray.shape and np.array_equal(g, gray):
            return xy, desc
    return detect_sift_gray(gray, n_features, max_side)


def detect_sift_gray(gray: np.ndarray, n_features: int, max_side: int | None) -> tuple[np.ndarray, np.ndarray]:
    """`detect_sift` of a gray (H, W) uint8 image, without looking for a result detected ahead."""
    import cv2

    s = 1.0
    if max_side and max(gray.shape) > max_side:
        s = max_side / max(gray.shape)
        gray = cv2.resize(gray, (round(gray.shape[1] * s), round(gray.shape[0] * s)), interpolation=cv2.INTER_AREA)
    kps, desc = _sift(n_features).detectAndCompute(gray, None)
    if desc is None or not kps:
        return np.zeros((0, 2)), np.zeros((0, 128), np.uint8)
    xy = colmap_from_opencv_px(np.array([k.pt for k in kps], float)) / s  # COLMAP's convention scales exactly
    return xy, rootsift_u8(desc)


def detect_sift_ahead(frames, n_features: int, max_side: int | None) -> None:
    """Start detecting SIFT on the first frame of `frames` (an iterator of (index, time, rgb), e.g.
    `FrameSource.frames()`, closed after that frame) in a thread of its own: the next `detect_sift` with
    these settings returns that result when its frame equals this one, and detects as usual otherwise.

    A tracked video's first frame is relocalised with SIFT of the whole frame, which is most of the time to
    the first composited frame once the set-up is done; OpenCV releases the GIL, so detected ahead it
    overlaps the set-up instead of following it. The result does not depend on the thread (OpenCV sorts
    the keypoints before keeping the strongest)."""
    from concurrent.futures import ThreadPoolExecutor

    def first():
        it = iter(frames)
        try:
            _, _, rgb = next(it)
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()  # the decoder of that one frame
        gray = to_gray(rgb)
        return (gray, *detect_sift_gray(gray, n_features, max_side))

    pool = ThreadPoolExecutor(1, thread_name_prefix="sift-ahead", initializer=name_native)
    _AHEAD[(n_features, max_side)] = pool.submit(first)
    pool.shutdown(wait=False)


def pairs_within(queries: np.ndarray, points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Every pair of a query (Q, 2) and a point (P, 2) at most `radius` apart: (query rows (M,), point rows
    (M,)) int64, by query, then point; the same pairs and order as a kd-tree's sorted ball queries
    concatenated (scipy's `cKDTree.query_ball_point`, whose import alone costs ~0.5 CPU s and holds the GIL).

    A grid of cells a little over `radius` wide: a point within `radius` of a query lies in the query's cell
    or one of its 8 neighbours; the squared distance is compared with `radius` squared, as the tree does."""
    q = np.asarray(queries, np.float64).reshape(-1, 2)
    p = np.asarray(points, np.float64).reshape(-1, 2)
    none = np.zeros(0, np.int64)
    if len(q) == 0 or len(p) == 0 or not radius >= 0:
        return none, none
    cell = max(radius, 1e-6) * 1.0001  # wider than the radius: a rounded division cannot skip a cell
    pc = np.floor(p / cell).astype(np.int64)
    qc = np.floor(q / cell).astype(np.int64)
    lo = np.minimum(pc.min(0), qc.min(0) - 1)
    pc, qc = pc - lo, qc - lo  # every neighbour cell of a query at >= 0
    width = int(max(pc[:, 0].max(), qc[:, 0].max() + 1)) + 1
    order = np.argsort(pc[:, 1] * width + pc[:, 0], kind="stable")
    keys = (pc[:, 1] * width + pc[:, 0])[order]
    qi_parts, pj_parts = [], []
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            k = (qc[:, 1] + dy) * width + qc[:, 0] + dx
            a, b = np.searchsorted(keys, k, "left"), np.searchsorted(keys, k, "right")
            n = b - a
            offs = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
            qi_parts.append(np.repeat(np.arange(len(q)), n))
            pj_parts.append(order[np.repeat(a, n) + offs])
    qi, pj = np.concatenate(qi_parts), np.concatenate(pj_parts)
    d = q[qi] - p[pj]
    keep = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] <= radius * radius
    qi, pj = qi[keep], pj[keep]
    o = np.lexsort((pj, qi))
    return qi[o].astype(np.int64), pj[o].astype(np.int64)


def match_to_map(
    img: np.ndarray, matcher: MapMatcher, n_features: int, max_side: int | None, ratio: float = 0.8
) -> tuple[np.ndarray, np.ndarray]:
    """SIFT of a frame matched to the whole map: xy (M, 2) OpenCV pixels, map point rows (M,) int64."""
    xy, desc = detect_sift(img, n_features, max_side)
    qi, pid = matcher.match(desc, ratio)
    return opencv_from_colmap_px(xy[qi]), pid.astype(np.int64)


def map_matcher(tmap, wait: bool = True):
    """The `MapMatcher` of a tracking map's descriptors, built once per map object and shared (the focal
    check and the tracker of one run match against the same index).

    Building the index takes a large share of the first frame's time (its FLANN trees over every
    observation); `wait=False` starts it in a background thread and returns None, so that it overlaps the
    run's other set-up (OpenCV releases the GIL); a later call waits for it.
    """
    fut = tmap.__dict__.get("_matcher")
    if fut is None:
        from concurrent.futures import Future, ThreadPoolExecutor

        if wait:
            fut = Future()
            fut.set_result(MapMatcher(tmap.obs_desc, tmap.obs_point))
        else:
            pool = ThreadPoolExecutor(1, thread_name_prefix="map-matcher", initializer=name_native)
            fut = pool.submit(MapMatcher, tmap.obs_desc, tmap.obs_point)
            pool.shutdown(wait=False)
        tmap.__dict__["_matcher"] = fut
    return fut.result() if wait else None


class MapMatcher:
    """Nearest-neighbour search of frame descriptors among the map's observation descriptors (FLANN kd-trees).

    The ratio test compares the best match with the best match of a *different* 3D point, so several
    observations of one point do not make it ambiguous.
    """

    def __init__(self, obs_desc: np.ndarray, obs_point: np.ndarray, trees: int = 4, checks: int = 64):
        import cv2

        self.obs_point = np.asarray(obs_point)
        self._desc = np.ascontiguousarray(obs_desc, np.float32)
        self._flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": trees}, {"checks": checks})
        self._flann.add([self._desc])
        self._flann.train()

    def match(self, desc: np.ndarray, ratio: float = 0.8, k: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """Matches of frame descriptors (N, 128): (frame indices (M,), map point rows (M,)), one per point."""
        if len(desc) == 0 or len(self._desc) < 2:
            return np.zeros(0, int), np.zeros(0, int)
        knn = self._flann.knnMatch(np.ascontiguousarray(desc, np.float32), k=min(k, len(self._desc)))
        qi, pi, dist = [], [], []
        for ms in knn:
            if not ms:
                continue
            best = ms[0]
            p0 = self.obs_point[best.trainIdx]
            second = next((m for m in ms[1:] if self.obs_point[m.trainIdx] != p0), None)
            if second is not None and best.distance > ratio * second.distance:
                continue
            qi.append(best.queryIdx)
            pi.append(p0)
            dist.append(best.distance)
        if not qi:
            return np.zeros(0, int), np.zeros(0, int)
        qi, pi, dist = np.array(qi), np.array(pi), np.array(dist)
        order = np.argsort(dist)  # keep the best frame feature per 3D point
        _, first = np.unique(pi[order], return_index=True)
        keep = order[first]
        return qi[keep], pi[keep]
