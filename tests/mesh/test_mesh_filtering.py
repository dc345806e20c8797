"""Mesh filter: floaters and long-edged triangles go, decimation reaches its target, colours survive."""

import numpy as np
import open3d as o3d

from occlusar.mesh.filtering import decimate, edge_components, filter_mesh, remove_long_edges, remove_small_components


def _sphere(radius, centre, resolution):
    m = o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=resolution)
    m.translate(centre)
    return m


def test_small_component_floater_is_removed():
    main = _sphere(1.0, (0, 0, 0), 40)
    floater = _sphere(0.05, (3, 0, 0), 5)
    mesh = main + floater
    n_main = len(main.triangles)
    comps, faces = remove_small_components(mesh, 0.05)
    assert comps == 1 and faces == len(floater.triangles)
    assert len(mesh.triangles) == n_main
    assert np.asarray(mesh.vertices)[:, 0].max() < 1.01


def test_long_edge_triangles_are_removed():
    grid = o3d.geometry.TriangleMesh.create_box(1, 1, 0.01).subdivide_midpoint(4)
    V = np.asarray(grid.vertices).tolist()
    F = np.asarray(grid.triangles).tolist()
    V += [[0, 0, 5], [0.05, 0, 5]]
    F.append([0, len(V) - 2, len(V) - 1])  # a sliver reaching 5 m away
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F))
    assert remove_long_edges(mesh, 4.0) == 1
    assert np.asarray(mesh.vertices)[:, 2].max() < 0.02


def test_decimation_hits_the_target_and_keeps_colours():
    mesh = _sphere(1.0, (0, 0, 0), 100)
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.tile([0.2, 0.5, 0.8], (len(mesh.vertices), 1)))
    assert len(mesh.triangles) > 15000
    out = decimate(mesh, 5000)
    assert 4500 <= len(out.triangles) <= 5000
    assert out.has_vertex_colors()
    assert np.allclose(np.asarray(out.vertex_colors).mean(0), [0.2, 0.5, 0.8], atol=0.02)
    r = np.linalg.norm(np.asarray(out.vertices), axis=1)
    assert np.abs(r - 1).max() < 0.02


def test_filter_mesh_end_to_end_stats():
    mesh = _sphere(1.0, (0, 0, 0), 60) + _sphere(0.02, (2, 2, 2), 4)
    out, st = filter_mesh(mesh, max_faces=3000)
    assert st["components_removed"] == 1
    assert st["faces"] <= 3000 and st["faces"] == len(out.triangles)
    r = np.linalg.norm(np.asarray(out.vertices), axis=1)
    assert np.abs(r - 1).max() < 0.03  # smoothing kept the shape


def test_edge_components_are_open3ds_partition():
    # spheres of different sizes, one touching another at a single vertex only (not joined), one sharing an
    # edge through an extra face (joined), a lone face, and a face repeated
    parts = [o3d.geometry.TriangleMesh.create_sphere(r, resolution=res) for r, res in ((1.0, 10), (0.5, 6), (0.2, 4))]
    v, f, off = [], [], 0
    for k, m in enumerate(parts):
        v.append(np.asarray(m.vertices) + [3.0 * k, 0, 0])
        f.append(np.asarray(m.triangles) + off)
        off += len(m.vertices)
    f = np.concatenate(f)
    f = np.r_[f, [[f[0, 0], off, off + 1]], [[f[0, 0], f[0, 1], off + 2]], [[off + 3, off + 4, off + 5]], f[:1]]
    v = np.concatenate(v + [np.random.default_rng(0).uniform(-1, 1, (6, 3))])
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f))
    want, want_counts, _ = mesh.cluster_connected_triangles()
    got, counts = edge_components(f, len(v))
    pairs = np.unique(np.c_[np.asarray(want), got], axis=0)
    assert len(counts) == len(want_counts) == len(pairs) >= 5  # one-to-one: the same partition
    assert sorted(counts) == sorted(np.asarray(want_counts))
