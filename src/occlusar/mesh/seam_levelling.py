"""Colour levelling across seams: a smooth additive correction per patch vertex, so that patches cut from
different photos meet without a step (mvs-texturing's global seam levelling, Waechter et al. 2014).

Unknowns: one RGB offset g per texture vertex (a mesh vertex in one patch). Least squares over
  - every seam vertex, for each pair of its patches a, b: (f_a + g_a) - (f_b + g_b) = 0, where f is the
    vertex's colour in the patch's photo;
  - every edge inside a patch: smoothness x (g_i - g_j) = 0, so the correction is low-frequency and spreads
    into the patch instead of a halo at its border;
  - a small pull of every g towards 0, which fixes the free constant; or, with a consensus colour c per vt
    (the mean over the photos that see the vertex), a pull of f + g towards c: the whole patch moves to the
    colour the photos agree on, not to one photo's exposure and white balance (still low-frequency).
The offsets are then interpolated over the texels of each triangle (`raster.fill_triangles`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .atlas import Atlas


def seam_pairs(atlas: Atlas) -> np.ndarray:
    """(S, 2) vt index pairs of the same mesh vertex in two textured patches (chained: a-b, b-c, ...)."""
    textured = atlas.patch_label[atlas.vt_patch] >= 0
    idx = np.flatnonzero(textured)
    idx = idx[np.argsort(atlas.vt_vertex[idx], kind="stable")]
    same = atlas.vt_vertex[idx[1:]] == atlas.vt_vertex[idx[:-1]]
    return np.stack([idx[:-1][same], idx[1:][same]], 1)


def patch_edges(atlas: Atlas) -> np.ndarray:
    """(E, 2) unique vt index pairs joined by a triangle edge (both ends in the same patch by construction)."""
    c = atlas.corner_vt
    e = np.concatenate([c[:, [0, 1]], c[:, [1, 2]], c[:, [2, 0]]])
    return np.unique(np.sort(e, 1), axis=0)


def seam_offsets(
    atlas: Atlas,
    colours: np.ndarray,
    smoothness: float,
    regularisation: float = 1e-3,
    consensus: np.ndarray | None = None,
    consensus_weight: float = 0.0,
) -> np.ndarray:
    """Per-vt additive RGB correction (T, 3) float32, in the units of `colours`.

    colours : (T, 3) float, each vt's colour sampled in its own patch's photo (ignored for the fill block);
    consensus : (T, 3) float or None, the colour the photos agree on at each vt; with consensus_weight > 0
    each g is pulled towards consensus - colours with that weight (in place of the pull towards 0).
    """
    T = len(atlas.vt_vertex)
    seams, edges = seam_pairs(atlas), patch_edges(atlas)
    if len(seams) == 0:
        return np.zeros((T, 3), np.float32)
    rows = [
        sp.coo_matrix(
            (
                np.r_[np.ones(len(seams)), -np.ones(len(seams))],
                (np.tile(np.arange(len(seams)), 2), np.r_[seams[:, 0], seams[:, 1]]),
            ),
            shape=(len(seams), T),
        ),
        sp.coo_matrix(
            (
                np.r_[np.full(len(edges), smoothness), np.full(len(edges), -smoothness)],
                (np.tile(np.arange(len(edges)), 2), np.r_[edges[:, 0], edges[:, 1]]),
            ),
            shape=(len(edges), T),
        ),
    ]
    A = sp.vstack(rows).tocsr()
    b = np.zeros((A.shape[0], 3))
    b[: len(seams)] = colours[seams[:, 1]] - colours[seams[:, 0]]
    pull = np.full(T, regularisation)
    target = np.zeros((T, 3))
    if consensus is not None and consensus_weight > 0:
        known = np.all(np.isfinite(consensus), 1)
        pull[known] = consensus_weight**2
        target[known] = consensus[known] - colours[known]
    M = (A.T @ A + sp.diags(pull)).tocsc()
    rhs = A.T @ b + pull[:, None] * target
    # one sparse LU for the three channels, where Jacobi-preconditioned conjugate gradients needed 10x the
    # time (the low-frequency modes converge slowly). M is symmetric positive definite: ordered on M + M^T
    # (minimum degree) with diagonal pivots it factors in 0.7 CPU-s against COLAMD's 2.6 on Sceaux's 88k
    # unknowns, the solutions 3e-14 apart (relative)
    lu = spla.splu(M, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    g = lu.solve(np.ascontiguousarray(rhs, np.float64))
    g[atlas.patch_label[atlas.vt_patch] < 0] = 0.0
    return g.astype(np.float32)
