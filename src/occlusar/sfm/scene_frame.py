"""Upright scene frame of an SfM model: up direction, floor, dominant wall, origin (pure functions).

The frame built here has z up, the floor at z = 0, x along the dominant wall (y into it, away from the
cameras) when there is one, and its origin on the floor under the middle of the photographed area.
Everything takes arrays in the SfM model's frame and returns arrays; nothing reads files.

Planes are (n, d) with n a unit normal: a point X lies on the plane when n . X = d, at height n . X - d.
Camera axes are OpenCV's (x right, y down, z forward), so a photo's "up" is its -y axis.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

MAX_ROLL_DEG = 20.0
"""A photo whose x axis leaves the horizontal plane by more than this is held sideways: left out of the up estimate."""
SPREAD_WARN_DEG = 5.0


@dataclass(frozen=True)
class UpEstimate:
    """up (3,) unit vector in the model frame; spread_deg = RMS of the photos' roll about it; outliers: indices."""

    up: np.ndarray
    spread_deg: float
    outliers: tuple[int, ...]
    degenerate: bool
    """True when the photos' x axes are nearly parallel (all facing one way): up then leans on their -y axes."""


@dataclass(frozen=True)
class Plane:
    normal: np.ndarray
    d: float
    inliers: np.ndarray
    """(P,) bool over the points it was fitted to."""

    def height(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points, float) @ self.normal - self.d


def up_from_cameras(
    cam_from_world: np.ndarray, wall_normal: np.ndarray | None = None, prior_weight: float = 1e-3
) -> UpEstimate:
    """Up direction from photos held upright: the direction orthogonal to every photo's x axis.

    cam_from_world : (N, 4, 4) or (N, 3, 3). Rolling a camera tilts its x axis out of the horizontal
    plane while pitching it does not, so the x axes fix up whatever the photos look at; their mean -y
    axis breaks the tie when the x axes are all parallel (a small `prior_weight`), and gives the sign.
    `wall_normal` (3,), a large vertical plane's normal, adds the constraint up . n = 0.
    Photos rolled by more than MAX_ROLL_DEG are left out (held sideways) and reported as outliers.
    """
    R = np.asarray(cam_from_world, float)[:, :3, :3]
    x_axes, up_axes = R[:, 0, :], -R[:, 1, :]  # rows of cam_from_world: camera axes in the world frame
    keep = np.ones(len(R), bool)
    for _ in range(3):
        up, degenerate = _orthogonal_direction(x_axes[keep], up_axes[keep], wall_normal, prior_weight)
        roll = np.degrees(np.arcsin(np.clip(np.abs(x_axes @ up), 0.0, 1.0)))
        new_keep = roll <= MAX_ROLL_DEG
        if new_keep.sum() < 2 or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    roll = np.degrees(np.arcsin(np.clip(np.abs(x_axes @ up), 0.0, 1.0)))
    spread = float(np.sqrt(np.mean(roll[keep] ** 2))) if keep.any() else 90.0
    return UpEstimate(up, spread, tuple(int(i) for i in np.flatnonzero(~keep)), degenerate)


def _orthogonal_direction(x_axes, up_axes, wall_normal, prior_weight) -> tuple[np.ndarray, bool]:
    m = up_axes.mean(0)
    m /= np.linalg.norm(m)
    A = x_axes.T @ x_axes / len(x_axes)
    if wall_normal is not None:
        n = np.asarray(wall_normal, float)
        A = A + np.outer(n, n)
    evals = np.linalg.eigvalsh(A)
    degenerate = bool(evals[1] < 10 * prior_weight)
    if not degenerate:  # the x axes alone fix up: keep the prior only as a tie-breaker, without its bias
        prior_weight *= 1e-4
    A = A + prior_weight * (np.eye(3) - np.outer(m, m))
    w, V = np.linalg.eigh(A)
    up = V[:, 0]
    up = up if up @ m > 0 else -up
    return up / np.linalg.norm(up), degenerate


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane (n (3,), d) through points (P, 3), P >= 3."""
    c = points.mean(0)
    n = np.linalg.svd(points - c, full_matrices=False)[2][-1]
    return n, float(n @ c)


def ransac_plane(
    points: np.ndarray,
    threshold: float,
    axis: np.ndarray,
    angle_range_deg: tuple[float, float],
    rng: np.random.Generator,
    hypotheses: int = 400,
    max_score_points: int = 5000,
    accept=None,
    axis_hypotheses: int = 0,
) -> Plane | None:
    """Largest plane whose normal makes an angle within `angle_range_deg` with `axis` (3,).

    points : (P, 3). Three-point hypotheses outside the angle range (or refused by `accept(n, d)`) are
    dropped before scoring; the best is refined by least squares on its inliers (a few rounds, the
    normal free but kept in range). `axis_hypotheses` more hypotheses have the normal `axis` itself
    through one random point each: a plane of few points among many is found that way when `axis` is
    nearly its normal. Returns None when no hypothesis survives.
    """
    P = len(points)
    if P < 3:
        return None
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    idx = rng.integers(0, P, (hypotheses * 30, 3))
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    n, a = n[ok] / norm[ok, None], a[ok]
    n *= np.where(n @ axis < 0, -1.0, 1.0)[:, None]
    ang = np.degrees(np.arccos(np.clip(n @ axis, -1.0, 1.0)))
    ok = (ang >= angle_range_deg[0]) & (ang <= angle_range_deg[1])
    n, a = n[ok][:hypotheses], a[ok][:hypotheses]
    if axis_hypotheses:
        n = np.concatenate([n, np.tile(axis, (axis_hypotheses, 1))])
        a = np.concatenate([a, points[rng.integers(0, P, axis_hypotheses)]])
    d = np.einsum("ij,ij->i", n, a)
    if accept is not None and len(n):
        good = np.array([accept(ni, di) for ni, di in zip(n, d)], bool)
        n, d = n[good], d[good]
    if len(n) == 0:
        return None
    sub = points if P <= max_score_points else points[rng.choice(P, max_score_points, replace=False)]
    scores = (np.abs(sub @ n.T - d) < threshold).sum(0)
    best = int(np.argmax(scores))
    return _refine(points, n[best], float(d[best]), threshold, axis, angle_range_deg)


def _refine(points, n, d, threshold, axis, angle_range_deg, rounds: int = 5) -> Plane:
    inl = np.abs(points @ n - d) < threshold
    for _ in range(rounds):
        if inl.sum() < 3:
            break
        n2, d2 = fit_plane(points[inl])
        if n2 @ axis < 0:
            n2, d2 = -n2, -d2
        ang = np.degrees(np.arccos(np.clip(n2 @ axis, -1.0, 1.0)))
        if not angle_range_deg[0] <= ang <= angle_range_deg[1]:
            break
        n, d = n2, d2
        new = np.abs(points @ n - d) < threshold
        if np.array_equal(new, inl):
            break
        inl = new
    return Plane(n, float(d), inl)


@dataclass(frozen=True)
class FrameEstimate:
    """scene_from_sfm (4, 4): X_scene = s R X_sfm + t; z up, floor z = 0; stats for the manifest."""

    scene_from_sfm: np.ndarray
    up: np.ndarray
    """(3,) up in the SfM frame."""
    floor: Plane | None
    wall_normal: np.ndarray | None
    stats: dict = field(default_factory=dict)


def scene_size(points: np.ndarray, centres: np.ndarray) -> float:
    """A length scale of the scene in model units: median distance of the points from the nearest camera."""
    sub = points[:: max(1, len(points) // 2000)]
    dist = np.linalg.norm(sub[:, None, :] - centres[None, :, :], axis=2).min(1)
    return float(np.median(dist))


def estimate_scene_frame(
    points: np.ndarray,
    cam_from_world: np.ndarray,
    scale: float = 1.0,
    floor_point: np.ndarray | None = None,
    seed: int = 0,
    plane_threshold: float = 0.01,
) -> FrameEstimate:
    """Upright frame of a reconstruction.

    points : (P, 3) sparse points, SfM frame. cam_from_world : (N, 4, 4) registered photos.
    scale : metres per model unit (1: the frame stays in model units).
    floor_point : (3,) a point that should lie on the floor (a flat marker's centre), SfM frame: the floor
    passes through it, unless a floor plane lies more than twice the plane threshold away from it (the
    marker is on a table: the plane is the floor).
    plane_threshold : inlier distance of plane fits, as a fraction of `scene_size`.
    Order: up from the photos; the floor (largest near-horizontal plane below the cameras) and then the
    dominant vertical plane refine it (`UpInformation`; the wall only when its tilt from the up found
    without it is within the expected error, recorded as wall_tilt_before_deg); x/y from that wall;
    origin under the middle.
    """
    points = np.asarray(points, float).reshape(-1, 3)
    cfw = np.asarray(cam_from_world, float)
    centres = -np.einsum("nji,nj->ni", cfw[:, :3, :3], cfw[:, :3, 3])
    rng = np.random.default_rng(seed)
    size = scene_size(points, centres) if len(points) else 1.0
    thr = plane_threshold * size
    cams = up_from_cameras(cfw)
    up = cams.up
    stats: dict = {
        "up_spread_deg": round(cams.spread_deg, 3),
        "up_outlier_photos": len(cams.outliers),
        "up_source": "photos",
        "scene_size_units": size,
    }

    photos = UpInformation.from_photos(cfw, cams)
    window = float(np.clip(3 * photos.sigma_deg() + 3.0, 5.0, 15.0))  # the photos' weakest direction
    floor = _find_floor(points, up, centres, thr, rng, max_angle_deg=window)
    info = photos
    if floor is not None:
        stats["up_photos_vs_floor_deg"] = round(_angle(up, floor.normal), 3)
        info = info.with_plane(floor.normal, _normal_variance(points[floor.inliers]), horizontal=True)
        up = info.up(cams.up)
        stats["up_source"] = "photos + floor plane"
    wall = _find_wall(points if floor is None else points[~floor.inliers], up, thr, rng)
    if wall is not None:
        # the wall's tilt from the up found without it: an independent check of verticality
        tilt = abs(90.0 - _angle(up, wall.normal))
        stats["wall_tilt_before_deg"] = round(tilt, 3)
        stats["wall_tilt_photos_deg"] = round(abs(90.0 - _angle(cams.up, wall.normal)), 3)
        stats["photos_sigma_towards_wall_deg"] = round(photos.sigma_deg(wall.normal), 3)
        rest = points[~floor.inliers] if floor is not None else points  # what the wall was fitted on
        wall_info = photos.with_plane(wall.normal, _normal_variance(rest[wall.inliers]), horizontal=False)
        if tilt <= max(1.0, 4 * info.sigma_deg(wall.normal)):
            info = info.with_plane(wall.normal, _normal_variance(rest[wall.inliers]), horizontal=False)
            up = info.up(cams.up)
            stats["up_source"] += " + wall plane"
        elif floor is not None and (
            abs(90.0 - _angle(cams.up, wall.normal)) <= max(1.0, 4 * photos.sigma_deg(wall.normal))
        ):
            # photos and wall agree, the floor does not: ground slopes, buildings do not lean
            up = wall_info.up(cams.up)
            stats["up_source"] = "photos + wall plane"
            log.warning(
                "the floor slopes %.1f deg from the vertical of the main wall and the photos; up follows the wall",
                _angle(up, floor.normal),
            )
    if floor is not None:
        stats["floor_slope_deg"] = round(_angle(up, floor.normal), 3)
    stats["floor_inliers"] = int(floor.inliers.sum()) if floor is not None else 0
    stats["wall_inliers"] = int(wall.inliers.sum()) if wall is not None else 0

    heights = points @ up
    above = None if floor_point is None or floor is None else float(floor.height(floor_point))
    if above is not None:
        stats["marker_above_floor_plane_units"] = above
    if floor_point is not None and (above is None or abs(above) <= 2 * thr):
        floor_h = float(np.asarray(floor_point, float) @ up)
        stats["floor_source"] = "marker"
    elif floor is not None:  # a marker well above the floor plane lies on a table: the plane is the floor
        floor_h = floor.d
        stats["floor_source"] = "plane"
    else:
        floor_h = float(np.percentile(heights, 2)) if len(points) else float((centres @ up).min())
        stats["floor_source"] = "lowest points"
    y_axis = _horizontal(wall.normal if wall is not None else _mean_view_direction(cfw), up)
    if wall is not None:
        stats["wall_source"] = "wall plane"
        if np.median(centres @ wall.normal) > wall.d:  # y points from the cameras into the wall
            y_axis = -y_axis
    else:
        stats["wall_source"] = "view direction"
    x_axis = np.cross(y_axis, up)
    R = np.stack([x_axis, y_axis, up])
    middle = np.median(points, axis=0) if len(points) else centres.mean(0)
    origin = middle - (middle @ up - floor_h) * up
    T = np.eye(4)
    T[:3, :3] = scale * R
    T[:3, 3] = -scale * R @ origin
    stats["cameras_above_floor_units"] = float(np.median(centres @ up) - floor_h)
    return FrameEstimate(T, up, floor, wall.normal if wall is not None else None, stats)


SYSTEMATIC_DEG = 0.1
"""Error floor of either up estimate (SfM's own rotation error, a slightly bent model) when weighing them."""


@dataclass(frozen=True)
class UpInformation:
    """What the photos and planes say about up, as a quadratic form: up = argmin u^T M u over unit u.

    A photo's x axis should be horizontal (u . x = 0, its roll with variance spread^2 + floor^2); a
    horizontal plane's normal should be u (|u - n|^2 over the plane's normal variance); a vertical
    plane's normal should be horizontal (u . n = 0). The form keeps each constraint's direction, so
    photos that all face one way constrain up only about their common x axis, and a floor or a wall
    fills in the rest; floor = SYSTEMATIC_DEG, the model's own error (a slightly bent model).
    """

    M: np.ndarray

    @classmethod
    def from_photos(cls, cam_from_world: np.ndarray, cams: UpEstimate) -> UpInformation:
        keep = np.setdiff1d(np.arange(len(cam_from_world)), cams.outliers)
        x = np.asarray(cam_from_world, float)[keep, 0, :3]
        var = np.radians(cams.spread_deg) ** 2 + np.radians(SYSTEMATIC_DEG) ** 2
        return cls(x.T @ x / var)

    def with_plane(self, normal: np.ndarray, variance: float, horizontal: bool) -> UpInformation:
        n = np.asarray(normal, float)
        var = variance + np.radians(SYSTEMATIC_DEG) ** 2
        return UpInformation(self.M + ((np.eye(3) - np.outer(n, n)) if horizontal else np.outer(n, n)) / var)

    def up(self, hint: np.ndarray) -> np.ndarray:
        """The minimiser, on the side of `hint`; `hint` breaks ties in directions nothing constrains."""
        h = np.asarray(hint, float)
        w, V = np.linalg.eigh(self.M + 1e-9 * np.trace(self.M) * (np.eye(3) - np.outer(h, h)))
        u = V[:, 0]
        return u if u @ h > 0 else -u

    def sigma_deg(self, direction: np.ndarray | None = None) -> float:
        """Standard deviation (deg) of up's tilt towards `direction` (default: the weakest one)."""
        w, V = np.linalg.eigh(self.M)
        if direction is None:
            return float(np.degrees(1.0 / np.sqrt(max(w[1], 1e-12))))  # w[0]: up itself, unconstrained
        d = np.asarray(direction, float)
        u = V[:, 0]
        d = d - (d @ u) * u
        nd = np.linalg.norm(d)
        if nd < 1e-9:
            return float(np.degrees(1.0 / np.sqrt(max(w[1], 1e-12))))
        d /= nd
        return float(np.degrees(1.0 / np.sqrt(max(d @ self.M @ d, 1e-12))))


def _normal_variance(inliers: np.ndarray) -> float:
    """Variance (rad^2) of the least-squares normal of a plane's inliers (P, 3): residual variance over
    the sum of squared in-plane distances along its narrower extent."""
    sv = np.linalg.svd(inliers - inliers.mean(0), compute_uv=False)  # sqrt(sum of squares) per axis
    residual_var = sv[2] ** 2 / max(len(inliers) - 3, 1)
    return float(residual_var / max(sv[1] ** 2, 1e-12))


def _find_floor(points, up, centres, thr, rng, max_angle_deg: float = 15.0, candidates: int = 2) -> Plane | None:
    """Largest plane within `max_angle_deg` of horizontal with 90 % of the cameras above it."""
    if len(points) < 30:
        return None
    found, rest = [], np.ones(len(points), bool)
    for _ in range(candidates):
        idx = np.flatnonzero(rest)
        pl = ransac_plane(
            points[idx],
            thr,
            up,
            (0.0, max_angle_deg),
            rng,
            accept=lambda n, d: np.mean(centres @ n > d) >= 0.9,
            axis_hypotheses=200,
        )
        if pl is None or pl.inliers.sum() < max(30, 0.03 * len(points)):
            break
        full = np.zeros(len(points), bool)
        full[idx[pl.inliers]] = True
        if _is_patch(points[full], thr):
            found.append(Plane(pl.normal, pl.d, full))
        rest &= ~full
    found = [p for p in found if np.mean(centres @ p.normal > p.d) >= 0.9]  # refits may have moved them
    if not found:
        return None
    return max(found, key=lambda p: p.inliers.sum())


def _find_wall(points, up, thr, rng, max_tilt_deg: float = 15.0) -> Plane | None:
    if len(points) < 30:
        return None
    pl = ransac_plane(points, thr, up, (90.0 - max_tilt_deg, 90.0), rng)
    if pl is None or pl.inliers.sum() < max(30, 0.05 * len(points)) or not _is_patch(points[pl.inliers], thr):
        return None
    return pl


def _is_patch(points: np.ndarray, thr: float) -> bool:
    """Whether inliers (P, 3) spread over a surface, not along a line (a horizontal band across a wall)."""
    return bool(np.linalg.svd(points - points.mean(0), compute_uv=False)[1] / np.sqrt(len(points)) > 5 * thr)


def _horizontal(v: np.ndarray, up: np.ndarray) -> np.ndarray:
    h = np.asarray(v, float) - (np.asarray(v, float) @ up) * up
    return h / np.linalg.norm(h)


def _mean_view_direction(cam_from_world: np.ndarray) -> np.ndarray:
    return cam_from_world[:, 2, :3].mean(0)  # row 2 of R: the optical axis in the world frame


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))
