"""Which photo textures each face: visibility by a depth test against the mesh, a resolution score, and
label smoothing so that neighbouring faces take the same photo (fewer seams).

As in mvs-texturing (Waechter et al. 2014) and OpenMVS's TextureMesh: the data term of a face in a view is
its projected area in pixels (resolution and viewing angle in one number), a view counts only where the face
passes a depth test against the mesh's own z-buffer in that view, and a Potts term charges each pair of
neighbouring faces with different labels.
"""

from __future__ import annotations

import numpy as np

from ..dense.views import DenseView
from .raster import bilinear_rgb, drop_outliers, face_tests, potts_step, zbuffer


def project_vertices(vertices: np.ndarray, view: DenseView) -> tuple[np.ndarray, np.ndarray]:
    """Pixel positions (N, 2) (OpenCV convention, view's working size) and depths (N,) of world points (N, 3)."""
    R, t, K = view.cam_from_world[:3, :3], view.cam_from_world[:3, 3], view.K_opencv
    # column arithmetic, not a (N, 3) x (3, 3) matmul: a BLAS call per view spends most of its time starting
    # threads on a loaded machine
    X, Y, Z = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    xc = R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z + t[0]
    yc = R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z + t[1]
    z = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z + t[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / z
        xy = np.stack([(K[0, 0] * xc + K[0, 1] * yc) * inv + K[0, 2], K[1, 1] * yc * inv + K[1, 2]], 1)
    return np.where(np.isfinite(xy), xy, -1e9), z


def face_geometry(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (F, 3) and centroids (F, 3) of the faces (F, 3) int of vertices (N, 3) float64, world frame."""
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-30
    return normal, tri.mean(axis=1)


def view_face_areas(
    vertices: np.ndarray,
    faces: np.ndarray,
    normal: np.ndarray,
    centroid: np.ndarray,
    view: DenseView,
    depth_tolerance: float,
    min_cos: float,
    visibility_size: int,
) -> tuple[np.ndarray, np.ndarray]:
    """One view's column of `face_view_areas`: (visible, inside), both (F,) float32.

    normal, centroid : (F, 3) from `face_geometry`; faces : (F, 3) int64 contiguous. A view's column
    depends on that view alone, so the views can be computed apart (one task per view) and stacked.
    """
    xy, z = project_vertices(vertices, view)
    xy_c, z_c = project_vertices(centroid, view)
    # the depth test runs on a smaller z-buffer: pixel centres map as (x + 0.5) s - 0.5
    s = min(1.0, visibility_size / max(view.width, view.height))
    ws, hs = max(1, int(round(view.width * s))), max(1, int(round(view.height * s)))
    zb = zbuffer((xy + 0.5) * s - 0.5, z, faces, ws, hs)
    visible = np.zeros((len(faces), 1), np.float32)
    inside = np.zeros_like(visible)
    face_tests(
        xy,
        z,
        xy_c,
        z_c,
        faces,
        normal,
        centroid,
        view.center,
        zb,
        s,
        view.width,
        view.height,
        min_cos,
        1.0 + depth_tolerance,
        inside,
        visible,
        0,
    )
    return visible[:, 0], inside[:, 0]


def face_view_areas(
    vertices: np.ndarray,
    faces: np.ndarray,
    views: list[DenseView],
    depth_tolerance: float,
    min_cos: float,
    visibility_size: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Projected area (pixels of each view's working size) of every face in every view.

    vertices : (N, 3) float64 world frame; faces : (F, 3) int. Returns (visible, inside), both (F, L)
    float32: `inside` is the area where the face lies wholly inside the image, in front of the camera and
    seen at more than acos(min_cos) from grazing; `visible` keeps it only where its three corners and
    centroid also pass the depth test (no farther than (1 + depth_tolerance) x the mesh's z-buffer, rendered
    at `visibility_size` px on the longer side), i.e. no other part of the mesh hides the face.
    """
    faces = np.ascontiguousarray(faces, np.int64)
    normal, centroid = face_geometry(vertices, faces)
    visible = np.zeros((len(faces), len(views)), np.float32)
    inside = np.zeros_like(visible)
    for li, view in enumerate(views):
        visible[:, li], inside[:, li] = view_face_areas(
            vertices, faces, normal, centroid, view, depth_tolerance, min_cos, visibility_size
        )
    return visible, inside


def select_labels(
    visible: np.ndarray, inside: np.ndarray, adjacency: np.ndarray, smoothness: float, iterations: int, seed: int = 0
) -> np.ndarray:
    """One view per face: argmin of data + Potts cost by iterated conditional modes.

    visible, inside : (F, L) float32 projected areas from `face_view_areas`; adjacency : (E, 2) int pairs
    of faces sharing an edge. Data cost of view l = 1 - area_l / max area (a face's best view costs 0),
    over visible views; a face visible in none falls back to the views it lies inside of (it may then show
    an occluder's colour) and keeps -1 if there are none. Each neighbour with another label adds
    `smoothness`. Returns labels (F,) int64, -1 = untextured.
    """
    F, L = visible.shape
    has_vis = visible.max(1) > 0
    area = np.where(has_vis[:, None], visible, inside)
    best = area.max(1)
    cost = np.where(area > 0, 1.0 - area / np.maximum(best, 1e-30)[:, None], np.inf).astype(np.float32)
    labels = np.where(best > 0, np.argmin(cost, 1), -1)
    if L < 2 or len(adjacency) == 0 or smoothness <= 0:
        return labels
    # neighbours of each face in CSR form
    pairs = np.concatenate([adjacency, adjacency[:, ::-1]])
    pairs = pairs[np.argsort(pairs[:, 0], kind="stable")]
    nb_start = np.searchsorted(pairs[:, 0], np.arange(F + 1)).astype(np.int64)
    nb = np.ascontiguousarray(pairs[:, 1], np.int64)
    labels = labels.astype(np.int64)
    rng = np.random.default_rng(seed)
    for _ in range(iterations):
        # half the faces at a time: simultaneous moves of neighbours can oscillate
        labels = potts_step(cost, labels, nb_start, nb, smoothness, rng.random(F) < 0.5)
    return labels


CONSISTENCY_BLUR_PX = 2.0
"""Blur (sigma, px) of the photos before a face's colour is read for the consistency check."""


def view_face_colours(
    centroid: np.ndarray, visible: np.ndarray, view: DenseView, image: np.ndarray, blur_px: float = CONSISTENCY_BLUR_PX
) -> np.ndarray:
    """(F, 3) float32 colour of each face in one view (the photo blurred by `blur_px`, at the projected
    centroid) where visible (F,) > 0, else 0. centroid : (F, 3) world; image : (h, w, 3) uint8 RGB."""
    import cv2

    out = np.zeros((len(centroid), 3), np.float32)
    sel = np.flatnonzero(visible > 0)
    if len(sel):
        blurred = cv2.GaussianBlur(image, (0, 0), blur_px)
        out[sel] = bilinear_rgb(blurred, project_vertices(centroid[sel], view)[0])
    return out


def drop_inconsistent(visible: np.ndarray, colours: np.ndarray, threshold: float) -> np.ndarray:
    """`visible` (F, L) with the views whose colour colours (F, L, 3) of a face disagrees with the others' set
    to 0 (see `consistent_views`)."""
    out = visible.copy()
    drop_outliers(out, colours, threshold)
    return out


def consistent_views(
    visible: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    views: list[DenseView],
    images: list[np.ndarray],
    threshold: float,
    blur_px: float = CONSISTENCY_BLUR_PX,
) -> np.ndarray:
    """`visible` (F, L) with the views whose colour of a face disagrees with the others' set to 0.

    Things in front of the scene that the mesh lacks (trees, people, a fringe of sky on an edge) are
    not caught by the depth test; they show in a few photos only. Per face seen by at least 3 views: the
    face's colour in each (the photo blurred by `blur_px`, at the projected centroid); views farther than
    `threshold` (RGB distance, 0-255) from the per-channel median of them are dropped (as mvs-texturing's
    photo-consistency check, with a median in place of its mean shift). Faces seen by fewer keep all.
    """
    centroid = vertices[faces].mean(axis=1)
    colours = np.zeros((len(faces), len(views), 3), np.float32)
    for li, (view, img) in enumerate(zip(views, images)):
        colours[:, li] = view_face_colours(centroid, visible[:, li], view, img, blur_px)
    return drop_inconsistent(visible, colours, threshold)
