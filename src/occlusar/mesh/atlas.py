"""The texture atlas: patches of faces textured by one photo, their UVs, and their packing into pages.

A patch is a connected set of faces with the same label (photo). Its UVs are its vertices' projections into
that photo, so the patch's texture is a crop of the photo, copied as it is: the projection of faces that pass
the depth test cannot fold over itself, and a crop keeps the photo's own resolution with no resampling (as
mvs-texturing and OpenMVS do). Crops, with `pad` pixels of the photo around them for bilinear and mip-map
filtering, are packed into pages of at most `page_size` x `page_size` texels by shelf packing (tallest first).

A general-purpose parametrisation (xatlas) would give fewer, rounder charts, but it took 88 s for the 102k
faces of the Sceaux mesh on this machine, several times the whole SfM.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..dense.views import DenseView
from .view_selection import project_vertices

FILL_SIZE = 4
"""Side (texels) of the flat grey block that faces seen by no photo map to."""


@dataclass(frozen=True)
class Atlas:
    """UVs of a mesh's face corners, grouped in patches, and where each patch's crop lies on which page.

    corner_vt : (F, 3) int, the texture vertex (vt) of each face corner; vt_vertex, vt_patch : (T,) int,
    mesh vertex and patch of each vt; vt_view_xy : (T, 2) float64, its pixel in the patch's photo (OpenCV
    convention, view working size); vt_page_xy : (T, 2) float64, its texel on the page (centres at integers);
    patch_label : (P,) int photo index of each patch (-1 for the untextured fill block, always last);
    patch_rect : (P, 4) int crop (x0, y0, w, h) in the photo; patch_page : (P,) int; patch_offset : (P, 2) int
    (x, y) of the crop on its page; page_sizes : [(width, height)] per page.
    """

    corner_vt: np.ndarray
    vt_vertex: np.ndarray
    vt_patch: np.ndarray
    vt_view_xy: np.ndarray
    vt_page_xy: np.ndarray
    patch_label: np.ndarray
    patch_rect: np.ndarray
    patch_page: np.ndarray
    patch_offset: np.ndarray
    page_sizes: list

    @property
    def face_page(self) -> np.ndarray:
        """(F,) page of each face."""
        return self.patch_page[self.vt_patch[self.corner_vt[:, 0]]]

    def page_uv(self) -> np.ndarray:
        """(T, 2) OBJ/OpenGL texture coordinates of every vt on its own page (v up from the bottom row)."""
        size = np.array(self.page_sizes, np.float64)[self.patch_page[self.vt_patch]]
        u = (self.vt_page_xy[:, 0] + 0.5) / size[:, 0]
        v = 1.0 - (self.vt_page_xy[:, 1] + 0.5) / size[:, 1]
        return np.stack([u, v], 1)


def label_patches(labels: np.ndarray, adjacency: np.ndarray) -> tuple[np.ndarray, int]:
    """Patch id (F,) of every labelled face (-1 for label -1) and the number of patches: connected
    components of the faces joined across shared edges whose two faces have the same label."""
    F = len(labels)
    a, b = adjacency[:, 0], adjacency[:, 1]
    keep = (labels[a] == labels[b]) & (labels[a] >= 0)
    graph = sp.coo_matrix((np.ones(int(keep.sum())), (a[keep], b[keep])), shape=(F, F))
    _, comp = connected_components(graph, directed=False)
    comp = np.where(labels >= 0, comp, -1)
    used, patch = np.unique(comp[labels >= 0], return_inverse=True)
    out = np.full(F, -1, np.int64)
    out[labels >= 0] = patch
    return out, len(used)


def shelf_pack(sizes: np.ndarray, page_size: int) -> tuple[np.ndarray, np.ndarray, list]:
    """Pack rectangles (P, 2) int (w, h) into pages of at most page_size x page_size, tallest first.

    The page width is about the square root of the total area (so a small scene gets a small page), at
    most page_size. Returns page (P,) int, offset (P, 2) int (x, y) and [(width, height)] per page (the
    height trimmed to what is used, rounded up to a multiple of 4).
    """
    sizes = np.asarray(sizes, np.int64)
    if (sizes > page_size).any():
        raise ValueError("a rectangle is larger than the page")
    total = float((sizes[:, 0] * sizes[:, 1]).sum())
    width = int(min(page_size, max(int(sizes[:, 0].max()), int(np.ceil(np.sqrt(total * 1.15))))))
    width = min(page_size, -(-width // 4) * 4)
    order = np.lexsort((-sizes[:, 0], -sizes[:, 1]))
    page = np.zeros(len(sizes), np.int64)
    offset = np.zeros((len(sizes), 2), np.int64)
    pages, p, x, y, shelf = [], 0, 0, 0, 0
    for i in order:
        w, h = sizes[i]
        if x + w > width:  # next shelf
            x, y, shelf = 0, y + shelf, 0
        if y + h > page_size:  # next page
            pages.append((width, y))
            p, x, y, shelf = p + 1, 0, 0, 0
        page[i], offset[i] = p, (x, y)
        x, shelf = x + w, max(shelf, h)
    pages.append((width, y + shelf))
    pages = [(w, min(page_size, -(-max(h, 1) // 4) * 4)) for w, h in pages]
    return page, offset, pages


def build_atlas(
    vertices: np.ndarray,
    faces: np.ndarray,
    labels: np.ndarray,
    adjacency: np.ndarray,
    views: list[DenseView],
    pad: int,
    page_size: int,
) -> Atlas:
    """Patches of same-label faces, their UVs (projections into their photo) and their packing.

    vertices : (N, 3) world frame; faces : (F, 3); labels : (F,) index into `views` or -1 (untextured:
    mapped to a FILL_SIZE block); adjacency : (E, 2) face pairs sharing an edge.
    """
    N = len(vertices)
    patch, P = label_patches(labels, adjacency)
    patch = np.where(patch >= 0, patch, P)  # the fill block is patch P
    keys = patch[:, None] * N + faces
    uniq, inverse = np.unique(keys.ravel(), return_inverse=True)
    corner_vt = inverse.reshape(faces.shape)
    vt_patch, vt_vertex = uniq // N, uniq % N
    patch_label = np.full(P + 1, -1, np.int64)
    patch_label[patch] = labels
    vt_xy = np.zeros((len(uniq), 2))
    vt_label = patch_label[vt_patch]
    for li, view in enumerate(views):
        sel = np.flatnonzero(vt_label == li)
        if len(sel):
            vt_xy[sel] = project_vertices(vertices[vt_vertex[sel]], view)[0]
    rect = np.zeros((P + 1, 4), np.int64)
    starts = np.searchsorted(vt_patch, np.arange(P + 1))
    has = np.bincount(vt_patch, minlength=P + 1) > 0
    lo = np.full((P + 1, 2), 0.0)
    hi = np.full((P + 1, 2), 0.0)
    lo[has] = np.minimum.reduceat(vt_xy, starts[has])
    hi[has] = np.maximum.reduceat(vt_xy, starts[has])
    for p in range(P):
        w, h = views[patch_label[p]].width, views[patch_label[p]].height
        x0 = max(0, int(np.floor(lo[p, 0])) - pad)
        y0 = max(0, int(np.floor(lo[p, 1])) - pad)
        x1 = min(w - 1, int(np.ceil(hi[p, 0])) + pad)
        y1 = min(h - 1, int(np.ceil(hi[p, 1])) + pad)
        rect[p] = (x0, y0, x1 - x0 + 1, y1 - y0 + 1)
    rect[P] = (0, 0, FILL_SIZE, FILL_SIZE)
    vt_xy[vt_patch == P] = (FILL_SIZE - 1) / 2.0
    page, offset, pages = shelf_pack(rect[:, 2:], page_size)
    vt_page_xy = vt_xy - rect[vt_patch, :2] + offset[vt_patch]
    return Atlas(corner_vt, vt_vertex, vt_patch, vt_xy, vt_page_xy, patch_label, rect, page, offset, pages)
