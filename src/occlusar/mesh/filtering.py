"""Mesh filtering: degenerate and long-edged triangles, small components (floaters), light smoothing, decimation.

All functions take and return an open3d.geometry.TriangleMesh (legacy), so they test without disk.
"""

from __future__ import annotations

import logging
import time

import numpy as np

log = logging.getLogger(__name__)


def clean(mesh):
    """Remove degenerate / duplicated triangles and unreferenced vertices (in place; returns the mesh)."""
    mesh.remove_degenerate_triangles()
    mesh.remove_duplicated_triangles()
    mesh.remove_duplicated_vertices()
    mesh.remove_unreferenced_vertices()
    return mesh


def remove_long_edges(mesh, factor: float) -> int:
    """Drop triangles whose longest edge exceeds `factor` x the median edge length; returns how many."""
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    if len(F) == 0:
        return 0
    e = np.stack([np.linalg.norm(V[F[:, i]] - V[F[:, (i + 1) % 3]], axis=1) for i in range(3)], 1)
    longest = e.max(1)
    bad = longest > factor * np.median(e)
    if bad.any():
        mesh.remove_triangles_by_mask(bad)
        mesh.remove_unreferenced_vertices()
    return int(bad.sum())


def remove_small_components(mesh, min_fraction: float) -> tuple[int, int]:
    """Drop connected components smaller than `min_fraction` of the largest one (floaters).

    Returns (components removed, triangles removed).
    """
    if len(mesh.triangles) == 0:
        return 0, 0
    labels, counts = edge_components(np.asarray(mesh.triangles), len(mesh.vertices))
    small = counts < min_fraction * counts.max()
    bad = small[labels]
    if bad.any():
        mesh.remove_triangles_by_mask(bad)
        mesh.remove_unreferenced_vertices()
    return int(small.sum()), int(bad.sum())


def edge_components(faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Faces (F, 3) joined through shared edges (not shared vertices alone), Open3D's
    `cluster_connected_triangles` partition: (labels (F,), faces per component (C,)).

    The same components as Open3D's (its numbering aside) from a sort of the edges, in a fraction of its
    time: Open3D builds a hash set of neighbours per face and the components' areas, unused here."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e.sort(axis=1)
    key = e[:, 0] * max(int(num_vertices), 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    key, face = key[order], np.tile(np.arange(len(f)), 3)[order]
    same = key[1:] == key[:-1]  # the faces of one edge lie next to each other: join each to the next
    a, b = face[:-1][same], face[1:][same]
    graph = coo_matrix((np.ones(len(a), np.int8), (a, b)), shape=(len(f), len(f)))
    _, labels = connected_components(graph, directed=False)
    return labels, np.bincount(labels)


def smooth(mesh, iterations: int):
    """Taubin smoothing (lambda/mu: no shrinkage; few iterations keep creases); returns the new mesh."""
    if iterations <= 0 or len(mesh.triangles) == 0:
        return mesh
    out = mesh.filter_smooth_taubin(number_of_iterations=int(iterations))
    out.vertex_colors = mesh.vertex_colors
    return out


def decimate(mesh, max_faces: int):
    """Quadric decimation to at most `max_faces` triangles (vertex colours kept); returns the new mesh."""
    if max_faces <= 0 or len(mesh.triangles) <= max_faces:
        return mesh
    return clean(mesh.simplify_quadric_decimation(target_number_of_triangles=int(max_faces)))


def filter_mesh(
    mesh,
    long_edge_factor: float = 4.0,
    min_component_fraction: float = 0.05,
    smooth_iterations: int = 2,
    max_faces: int = 0,
) -> tuple[object, dict]:
    """The whole mesh filter; returns (mesh, stats)."""
    n0 = len(mesh.triangles)
    clean(mesh)
    n_long = remove_long_edges(mesh, long_edge_factor)
    n_comp, n_comp_tri = remove_small_components(mesh, min_component_fraction)
    mesh = smooth(mesh, smooth_iterations)
    mesh.compute_vertex_normals()
    n_pre = len(mesh.triangles)
    t0 = time.perf_counter()
    mesh = decimate(mesh, max_faces)
    t_decimate = time.perf_counter() - t0
    mesh.compute_vertex_normals()
    stats = {
        "faces_fused": n0,
        "long_edge_faces_removed": n_long,
        "components_removed": n_comp,
        "component_faces_removed": n_comp_tri,
        "faces_before_decimation": n_pre,
        "faces": len(mesh.triangles),
        "vertices": len(mesh.vertices),
        "decimate_s": round(t_decimate, 2),
    }
    return mesh, stats
