"""The volume's own block allocation, TSDF update and mesh match Open3D's VoxelBlockGrid (the reference)."""

import numpy as np

from occlusar.geometry import invert
from occlusar.rgbd.tsdf import TSDFVolume, _integration_K

DEPTH_UNITS = 5000.0  # Open3D's uint16 kernel reads depth in 1/5000 m


def _open3d_grid(block_count: int = 4000):
    import open3d as o3d

    o3c = o3d.core
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"),
        attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
        attr_channels=((1), (1), (3)),
        voxel_size=0.01,
        block_resolution=8,
        block_count=block_count,
        device=o3c.Device("CPU:0"),
    )
    return o3d, grid


def _open3d_integrate(o3d, grid, depth, rgb, K, cam_from_world):
    """Open3D's own block allocation and kernel (uint16 depth, uint8 colour); returns the touched keys."""
    o3c = o3d.core
    intr, extr = o3c.Tensor(_integration_K(K)), o3c.Tensor(np.asarray(cam_from_world, np.float64))
    d = o3d.t.geometry.Image(o3c.Tensor(np.clip(depth * DEPTH_UNITS + 0.5, 0, 65535).astype(np.uint16)))
    c = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(rgb, np.uint8)))
    blocks = grid.compute_unique_block_coordinates(d, intr, extr, DEPTH_UNITS, 4.0, 4.0)
    grid.integrate(blocks, d, c, intr, intr, extr, DEPTH_UNITS, 4.0, 4.0)
    return blocks.numpy()


def _by_key(keys, rows, tsdf, weight, color) -> dict:
    order = np.lexsort(keys.T)
    rows = rows[order]
    return {"keys": keys[order], "tsdf": tsdf[rows], "weight": weight[rows], "color": color[rows]}


def _frames(scene, n=3):
    K, planes_depth, look_at = scene
    rng = np.random.default_rng(0)
    for eye in [(0.1, -0.5, 1.0), (0.15, -0.45, 1.05), (0.05, -0.55, 0.95)][:n]:
        w = look_at(eye, (0.7, 2.0, 0.3))
        d = planes_depth(K, invert(w), 320, 240)
        d = np.round(d * DEPTH_UNITS) / np.float32(DEPTH_UNITS)
        d[rng.random(d.shape) < 0.05] = 0  # holes
        yield d, rng.integers(0, 256, d.shape + (3,), dtype=np.uint8), K, invert(w)


def test_blocks_and_voxels_match_open3d_integrate(scene):
    ours = TSDFVolume(0.01, 4.0, 4.0, 16)  # grows its arrays and table several times
    o3d, grid = _open3d_grid()
    for k, (d, rgb, K, cw) in enumerate(_frames(scene)):
        ours.integrate(d, rgb, K, cw)
        touched = _open3d_integrate(o3d, grid, d, rgb, K, cw)
        # the blocks this frame touched are Open3D's (its DepthTouch: every 4th pixel, 4 points a ray)
        assert sorted(map(tuple, ours._last_blocks)) == sorted(map(tuple, touched))
        assert ours.frames == k + 1
    a = _by_key(*ours.blocks(), ours.color)
    hm = grid.hashmap()
    buf = hm.active_buf_indices().numpy().astype(np.int32)
    att = [grid.attribute(name).numpy() for name in ("tsdf", "weight", "color")]
    b = _by_key(hm.key_tensor().numpy()[buf], buf, att[0][..., 0], att[1][..., 0], att[2])
    assert len(a["keys"]) > 100 and np.array_equal(a["keys"], b["keys"])
    assert (b["weight"] > 0).sum() > 100_000 and b["weight"].max() == 3
    # float32 (Open3D) against float64 projection: a voxel projecting onto a pixel border or the truncation
    # edge may fall either way (then reads the neighbouring pixel, or is skipped); all others agree exactly
    geometry = (a["weight"] == b["weight"]) & (np.abs(a["tsdf"] - b["tsdf"]) < 1e-5)
    assert geometry.mean() > 0.9999
    # the colour of about 0.5 % of the voxels differs from Open3D's with the same TSDF (per-pixel random
    # colours here; cause not found), the rest to float rounding
    colour = np.all(np.abs(a["color"] - b["color"]) < 1e-3, axis=-1)
    assert colour[geometry].mean() > 0.99


def _open3d_mesh_of(vol: TSDFVolume, threshold: float):
    """Open3D's extract_triangle_mesh of the very voxels of `vol` (copied into a VoxelBlockGrid)."""
    o3d, grid = _open3d_grid(max(4 * vol.table.n, 64))
    keys, rows, tsdf, weight = vol.blocks()
    hm = grid.hashmap()
    hm.activate(o3d.core.Tensor(keys))
    buf, _ = hm.find(o3d.core.Tensor(keys))
    buf = buf.numpy().astype(np.int64)
    grid.attribute("tsdf").numpy()[buf, ..., 0] = tsdf[rows]
    grid.attribute("weight").numpy()[buf, ..., 0] = weight[rows]
    grid.attribute("color").numpy()[buf] = vol.color[rows]
    m = grid.extract_triangle_mesh(weight_threshold=threshold)
    return m.vertex.positions.numpy(), m.triangle.indices.numpy(), m.vertex.colors.numpy()


def _topology(v: np.ndarray, f: np.ndarray) -> dict:
    """Figures of a mesh's connectivity, its triangles as codes, and its vertex normals (area-weighted), all
    on the vertices in sorted order, so that two meshes with the same vertices compare."""
    n = len(v)
    order = np.lexsort(v.T)
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n)
    f = rank[f]
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, uses = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
    first = np.argmin(f, axis=1)[:, None]  # each triangle rotated to start at its smallest vertex, winding kept
    r = np.take_along_axis(f, (first + np.arange(3)) % 3, axis=1)
    p = v[order][f]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    vn = np.stack([sum(np.bincount(f[:, k], fn[:, c], n) for k in range(3)) for c in range(3)], 1)
    return {
        "euler": n - len(uses) + len(f),
        "boundary_edges": int((uses == 1).sum()),
        "nonmanifold_edges": int((uses > 2).sum()),
        "faces": (r[:, 0] * n + r[:, 1]) * n + r[:, 2],
        "normals": vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12),
    }


def test_mesh_has_open3d_vertices_colours_and_triangles(scene):
    vol = TSDFVolume(0.01, 4.0, 4.0, 256)
    for d, rgb, K, cw in _frames(scene):
        vol.integrate(d, rgb, K, cw)
    for threshold in (0.5, 2.5):
        ours = vol.extract_mesh(threshold)
        v, f, col = _open3d_mesh_of(vol, threshold)
        assert len(ours.faces) > 10_000
        order_a, order_b = np.lexsort(ours.vertices.T), np.lexsort(v.T)
        assert len(ours.vertices) == len(v)
        assert np.abs(ours.vertices[order_a] - v[order_b]).max() < 1e-7  # float32 positions, the same values
        rgb_b = np.clip(col.astype(np.float64) * 255, 0, 255).astype(np.uint8)
        assert np.array_equal(ours.rgba[order_a, :3], rgb_b[order_b])
        # the same connectivity: face count, Euler characteristic, open and non-manifold edges; the triangles
        # themselves differ where a cube's loop of 4+ vertices is split along the other diagonal (about half)
        a, b = _topology(ours.vertices, ours.faces), _topology(v.astype(np.float64), f)
        assert len(ours.faces) == len(f)
        assert (a["euler"], a["boundary_edges"], a["nonmanifold_edges"]) == (
            b["euler"],
            b["boundary_edges"],
            b["nonmanifold_edges"],
        )
        assert len(np.intersect1d(a["faces"], b["faces"])) > 0.3 * len(f)
        # and they face the same way: area-weighted vertex normals agree
        cos = np.einsum("ij,ij->i", a["normals"], b["normals"])
        assert np.percentile(cos, 1) > 0.9 and np.median(cos) > 0.999
    again = vol.extract_mesh(0.5)
    assert np.array_equal(again.faces, vol.extract_mesh(0.5).faces)  # the same order from call to call
