"""Printed square markers (ArUco, OpenCV's cv2.aruco): detection in photos, triangulation, metric scale.

A marker of known side length seen in at least two registered photos gives the model's scale: its four
corners are triangulated with the SfM cameras and scale = size / mean side length. The corners' residuals
(reprojection, and how far the triangulated quadrilateral is from a square) say whether the marker and
its stated size can be trusted. Corner order is OpenCV's (the marker's top-left, top-right,
bottom-right, bottom-left), the same in every photo.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..camera import colmap_from_opencv_px
from .model import SparseModel
from .triangulation import normalized_from_pixels, triangulate

log = logging.getLogger(__name__)

DICTIONARIES = ("4x4_50", "4x4_100", "5x5_50", "6x6_50", "apriltag_36h11")
"""--marker-dict values: OpenCV's DICT_4X4_50 ... and DICT_APRILTAG_36h11."""


def _dictionary(name: str):
    import cv2

    key = "DICT_" + name.upper().replace("APRILTAG_36H11", "APRILTAG_36h11")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, key))


def detect_markers(gray: np.ndarray, dictionary: str = "4x4_50") -> dict[int, np.ndarray]:
    """Markers in one image: {marker id: corners (4, 2) float64, COLMAP pixel convention}.

    gray : (H, W) uint8. Corners are refined to sub-pixel accuracy from the marker's edges
    (`refine_corners_by_edges`); an id seen twice in one image (ambiguous) is dropped.
    """
    import cv2

    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE  # refine_corners_by_edges does better
    detector = cv2.aruco.ArucoDetector(_dictionary(dictionary), params)
    corners, ids, _ = detector.detectMarkers(np.ascontiguousarray(gray))
    if ids is None:
        return {}
    ids = ids.ravel().tolist()
    out = {}
    smooth = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 0.7)
    for i, c in zip(ids, corners):
        if ids.count(i) == 1:
            c = np.asarray(c, float).reshape(4, 2)
            for _ in range(2):
                c = refine_corners_by_edges(smooth, c)
            out[int(i)] = colmap_from_opencv_px(c)
    return out


def refine_corners_by_edges(image: np.ndarray, corners: np.ndarray, reach: float = 2.0) -> np.ndarray:
    """Corners (4, 2) of a dark square on a light margin, moved to the intersections of its four edges.

    image : (H, W) float; corners in OpenCV's pixel convention (pixel centres at integers). Each edge
    point is where the intensity falls fastest across the edge (sub-pixel, along the edge's normal,
    within `reach` px), which is the true edge under any symmetric blur; a threshold-based contour
    (the detector's) sits inside it on small, blurred markers and shrinks them by a pixel or so.
    """
    from scipy.ndimage import map_coordinates

    centre = corners.mean(0)
    lines = []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        length = np.linalg.norm(b - a)
        if length < 4:
            return corners
        along = (b - a) / length
        normal = np.array([along[1], -along[0]])
        if normal @ (centre - a) < 0:
            normal = -normal  # pointing into the square (towards the dark side)
        t = np.linspace(0.15, 0.85, max(5, int(length)))
        offs = np.arange(-reach, reach + 1e-9, 0.1)
        pts = a[None, None] + (t[:, None, None] * (b - a)) + offs[None, :, None] * normal[None, None]
        prof = map_coordinates(image, [pts[..., 1].ravel(), pts[..., 0].ravel()], order=1).reshape(pts.shape[:2])
        grad = -np.gradient(prof, axis=1)  # intensity falls going inwards
        j = np.clip(np.argmax(grad, axis=1), 1, len(offs) - 2)
        rows = np.arange(len(t))
        g0, g1, g2 = grad[rows, j - 1], grad[rows, j], grad[rows, j + 1]
        den = g0 - 2 * g1 + g2
        sub = np.where(np.abs(den) > 1e-9, 0.5 * (g0 - g2) / np.where(np.abs(den) > 1e-9, den, 1.0), 0.0)
        edge = a + t[:, None] * (b - a) + (offs[j] + 0.1 * np.clip(sub, -1, 1))[:, None] * normal
        good = g1 > 0.25 * np.median(g1)
        if good.sum() < 3:
            return corners
        p0 = edge[good].mean(0)
        direction = np.linalg.svd(edge[good] - p0)[2][0]
        lines.append((p0, direction))
    out = np.empty_like(corners)
    for k in range(4):  # corner k joins edge k-1 (into it) and edge k (out of it)
        (p, u), (q, v) = lines[k - 1], lines[k]
        A = np.array([u, -v]).T
        if abs(np.linalg.det(A)) < 1e-6:
            return corners
        s = np.linalg.solve(A, q - p)
        out[k] = p + s[0] * u
    return out


def detect_in_images(images: dict[str, np.ndarray], dictionary: str = "4x4_50") -> dict[str, dict[int, np.ndarray]]:
    """{photo name: detect_markers(gray)} for photos with at least one marker."""
    out = {}
    for name, gray in images.items():
        found = detect_markers(gray, dictionary)
        if found:
            out[name] = found
    return out


@dataclass(frozen=True)
class MarkerEstimate:
    """One marker triangulated in the SfM frame.

    corners : (4, 3) model units; photos : names it was seen in; sides : (4,) side lengths, model units;
    reprojection_px : RMS corner reprojection error; squareness : RMS relative deviation of the 4 sides
    and 2 diagonals from those of the square they best fit (0 for a perfect square).
    """

    marker_id: int
    corners: np.ndarray
    photos: tuple[str, ...]
    sides: np.ndarray
    reprojection_px: float
    squareness: float

    @property
    def side(self) -> float:
        return float(self.sides.mean())

    @property
    def centre(self) -> np.ndarray:
        return self.corners.mean(0)

    @property
    def normal(self) -> np.ndarray:
        """Unit normal (3,) of the marker's plane, on the side its printed face looks at."""
        c = self.corners
        n = np.cross(c[1] - c[0], c[3] - c[0])  # x along the top edge, y down the left edge: n = x cross y
        return -n / np.linalg.norm(n)  # the marker's z axis points into the paper; its face looks along -z


def triangulate_markers(
    detections: dict[str, dict[int, np.ndarray]], model: SparseModel, min_photos: int = 2
) -> list[MarkerEstimate]:
    """Triangulate every marker id seen in at least `min_photos` registered photos of `model`."""
    by_name = {im.name: im for im in model.images.values()}
    seen: dict[int, list[tuple[str, np.ndarray]]] = {}
    for name, found in detections.items():
        if name in by_name:
            for mid, c in found.items():
                seen.setdefault(mid, []).append((name, c))
    out = []
    for mid, views in sorted(seen.items()):
        if len(views) < min_photos:
            log.warning(
                "marker %d is seen in %d registered photo(s) only (%s): not used",
                mid,
                len(views),
                ", ".join(n for n, _ in views),
            )
            continue
        cams = [model.cameras[by_name[n].camera_id] for n, _ in views]
        cfw = np.array([by_name[n].cam_from_world for n, _ in views])
        focal = np.array([c.K[0, 0] for c in cams])
        corners, errs = [], []
        for k in range(4):
            xn = np.array([normalized_from_pixels(cam, c[k : k + 1])[0] for cam, (_, c) in zip(cams, views)])
            t = triangulate(xn, cfw, focal)
            corners.append(t.xyz)
            errs.append(t.errors_px)
        corners = np.array(corners)
        sides = np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)
        out.append(
            MarkerEstimate(
                mid,
                corners,
                tuple(n for n, _ in views),
                sides,
                float(np.sqrt(np.mean(np.concatenate(errs) ** 2))),
                squareness(corners),
            )
        )
    return out


def squareness(corners: np.ndarray) -> float:
    """RMS relative deviation of a quadrilateral's (4, 3) sides and diagonals from a square of the same mean side."""
    sides = np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)
    diags = np.linalg.norm(corners[:2] - corners[2:], axis=1)
    a = sides.mean()
    rel = np.concatenate([sides / a - 1.0, diags / (a * np.sqrt(2.0)) - 1.0])
    return float(np.sqrt(np.mean(rel**2)))


@dataclass(frozen=True)
class MarkerScale:
    """Metres per model unit from markers, with the per-marker figures the manifest keeps."""

    scale: float
    marker_ids: tuple[int, ...]
    per_marker: dict
    """{id: {"photos", "side_units", "scale", "reprojection_px", "squareness"}}."""
    spread: float
    """Relative RMS spread of the per-marker scales (0 with one marker): a marker of another size shows here."""


def scale_from_markers(markers: list[MarkerEstimate], size_m: float) -> MarkerScale | None:
    """scale = size / mean side length over every marker (None when there is none)."""
    if not markers:
        return None
    sides = np.concatenate([m.sides for m in markers])
    scale = float(size_m / sides.mean())
    per = {
        m.marker_id: {
            "photos": len(m.photos),
            "side_units": m.side,
            "scale": size_m / m.side,
            "reprojection_px": round(m.reprojection_px, 4),
            "squareness": round(m.squareness, 5),
        }
        for m in markers
    }
    scales = np.array([p["scale"] for p in per.values()])
    spread = float(np.sqrt(np.mean((scales / scale - 1.0) ** 2)))
    return MarkerScale(scale, tuple(m.marker_id for m in markers), per, spread)
