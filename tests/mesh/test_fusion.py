"""Fusion of exact depth maps of a known plane: the fused points and Poisson return the plane."""

import numpy as np

from occlusar.dense.normals import depth_normals
from occlusar.geometry import se3
from occlusar.mesh.fusion import (
    carve_holes,
    fused_points,
    poisson_mesh,
    seen_past,
    trimmed_faces_to_keep_as_holes,
)

W, H = 120, 90
K = np.array([[100.0, 0, 59.5], [0, 100.0, 44.5], [0, 0, 1]])


def _frames():
    """Three cameras at z = 0 looking at the plane z = 2 (a box-free wall)."""
    frames = []
    for x in (-0.2, 0.0, 0.2):
        depth = np.full((H, W), 2.0, np.float32)
        rgb = np.full((H, W, 3), 200, np.uint8)
        frames.append((depth, rgb, K, se3(np.eye(3), np.array([-x, 0.0, 0.0]))))
    return frames


def test_fusion_recovers_a_plane():
    frames = _frames()
    voxel = 0.02
    cloud = fused_points(frames, [depth_normals(f[0], K) for f in frames], voxel)
    mesh = poisson_mesh(cloud, voxel, depth=7, trim_voxels=3.0)
    V = np.asarray(mesh.vertices)
    assert len(mesh.triangles) > 100
    assert np.abs(V[:, 2] - 2.0).max() < 0.5 * voxel + 1e-3
    # the fused plane spans what the cameras see: about 2.4 x 1.8 m at 2 m, plus the baseline
    assert V[:, 0].max() - V[:, 0].min() > 2.0
    assert mesh.has_vertex_colors()
    assert np.allclose(np.asarray(mesh.vertex_colors).mean(0), 200 / 255, atol=0.02)


def _grid(n):
    """An n x n grid of unit quads (2 n^2 faces) and each face's centre (F, 2)."""
    ij = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = ij[:-1, :-1].ravel(), ij[:-1, 1:].ravel(), ij[1:, 1:].ravel(), ij[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    y, x = np.divmod(np.concatenate([np.arange(n * n)] * 2), n)
    return faces, np.stack([x + 0.5, y + 0.5], 1)


def test_small_trimmed_patches_inside_the_surface_are_holes_and_the_rim_is_not():
    faces, c = _grid(20)
    hole = (np.abs(c[:, 0] - 10) < 2) & (np.abs(c[:, 1] - 10) < 2)  # 4 x 4 quads in the middle
    rim = (c.min(1) < 1) | (c.max(1) > 19)  # the outer ring: surface beyond the data
    island = np.zeros((2, 3), int) + len(faces)  # a separate, wholly trimmed blob (2 faces on new vertices)
    island += np.array([[0, 1, 2], [0, 2, 3]]) + 1000
    all_faces = np.concatenate([faces, island])
    trimmed = np.concatenate([hole | rim, [True, True]])
    keep = trimmed_faces_to_keep_as_holes(all_faces, trimmed, hole_fraction=0.1)
    assert keep[: len(faces)][hole].all()
    assert not keep[: len(faces)][rim].any()
    assert not keep[len(faces) :].any()  # touches no kept face
    assert not keep[~trimmed].any()
    # a hole larger than hole_fraction x the kept faces is cut like the rest
    assert not trimmed_faces_to_keep_as_holes(all_faces, trimmed, hole_fraction=0.02).any()


def test_poisson_spans_a_hole_the_points_leave_inside_a_wall():
    frames = []
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    for depth, rgb, k, pose in _frames():
        d = depth.copy()
        # no depth on a disc of the wall around (0, 0, 2): 0.25 m radius
        X = (u + 0.5 - K[0, 2]) / K[0, 0] * 2.0 - pose[0, 3]
        Y = (v + 0.5 - K[1, 2]) / K[1, 1] * 2.0
        d[np.hypot(X, Y) < 0.25] = 0
        frames.append((d, rgb, k, pose))
    voxel = 0.02
    cloud = fused_points(frames, [depth_normals(f[0], K) for f in frames], voxel)

    def covered(mesh):  # vertices within 0.15 m of the disc centre
        V = np.asarray(mesh.vertices)
        return int(np.sum(np.hypot(V[:, 0], V[:, 1]) < 0.15))

    open_ = poisson_mesh(cloud, voxel, depth=7, trim_voxels=1.5, hole_fraction=0.0)
    filled = poisson_mesh(cloud, voxel, depth=7, trim_voxels=1.5, hole_fraction=0.02)
    assert covered(open_) == 0 and covered(filled) > 10
    V = np.asarray(filled.vertices)
    assert np.abs(V[np.hypot(V[:, 0], V[:, 1]) < 0.15, 2] - 2.0).max() < 2 * voxel  # spanned flat, on the wall
    assert V[:, 0].max() - V[:, 0].min() < 3.0  # and no extrapolation beyond the wall


def _wall_with_a_gap(seen_through: float):
    """The wall of _frames with no depth on a disc of 0.25 m around (0, 0, 2) (the cloud), and the views the
    hole rule is given: depth `seen_through` on the disc (0: unknown, a side no photo sees; 2.5: a surface
    behind, seen through the gap)."""
    cloud_frames, views = [], []
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    for depth, rgb, k, pose in _frames():
        X = (u + 0.5 - K[0, 2]) / K[0, 0] * 2.0 - pose[0, 3]
        Y = (v + 0.5 - K[1, 2]) / K[1, 1] * 2.0
        disc = np.hypot(X, Y) < 0.25
        cloud_frames.append((np.where(disc, 0, depth).astype(np.float32), rgb, k, pose))
        views.append((np.where(disc, seen_through, depth).astype(np.float32), k, pose))
    voxel = 0.02
    cloud = fused_points(cloud_frames, [depth_normals(f[0], K) for f in cloud_frames], voxel)
    return cloud, views, voxel


def test_a_hole_the_photos_see_through_is_carved_and_one_they_do_not_see_stays():
    def centre_z(seen_through, views=True):
        cloud, vs, voxel = _wall_with_a_gap(seen_through)
        mesh = poisson_mesh(cloud, voxel, depth=7, trim_voxels=1.5, views=vs if views else None, carve_steps=12)
        V = np.asarray(mesh.vertices)
        return V[np.hypot(V[:, 0], V[:, 1]) < 0.15, 2], V, voxel

    z_unseen, _, voxel = centre_z(0.0)
    assert len(z_unseen) > 10 and np.abs(z_unseen - 2.0).max() < 2 * voxel  # no photo sees past: spanned, flat
    z_plain, _, _ = centre_z(2.5, views=False)
    assert np.abs(z_plain - 2.0).max() < 2 * voxel  # without views: the hole rule alone
    z_seen, V, _ = centre_z(2.5)
    # seen through: pushed back from the camera, 12 voxels at most, to where the photos allow
    assert len(z_seen) > 10 and z_seen.min() > 2.0 + 6 * voxel and z_seen.max() < 2.0 + 12.5 * voxel
    wall = np.hypot(V[:, 0], V[:, 1]) > 0.4
    assert np.abs(V[wall, 2] - 2.0).max() < 2 * voxel  # the wall around it stays


def test_seen_past_needs_known_depth_farther_than_the_tolerance():
    depth = np.full((H, W), 2.0, np.float32)
    depth[:, : W // 2] = 0  # left half unknown
    pose = se3(np.eye(3), np.zeros(3))
    # points on the optical axis row at x = +-0.3 (right half known, left unknown), at several depths
    P = np.array([[0.3, 0.0, 1.5], [0.3, 0.0, 1.97], [0.3, 0.0, 2.0], [0.3, 0.0, 2.5], [-0.3, 0.0, 1.5]])
    assert seen_past(P, [(depth, K, pose)]).tolist() == [True, False, False, False, False]
    assert not seen_past(P, []).any()


def test_carve_moves_a_membrane_back_and_leaves_its_rim():
    faces, c = _grid(10)
    V = np.stack(np.meshgrid(np.arange(11.0), np.arange(11.0)), -1).reshape(-1, 2) * 0.04 - 0.2
    V = np.concatenate([V, np.full((len(V), 1), 1.8)], 1)  # a 0.4 m membrane at z = 1.8, its normal -z
    N = np.tile([0.0, 0.0, -1.0], (len(V), 1))
    rim = (c.min(1) < 1) | (c.max(1) > 9)
    view = (np.full((H, W), 2.0, np.float32), K, se3(np.eye(3), np.zeros(3)))  # the wall behind, at 2 m
    moved, n = carve_holes(V, N, faces, ~rim, rim, [view], voxel_size=0.02, max_steps=20)
    inner = np.ones(len(V), bool)
    inner[faces[rim].ravel()] = False
    assert n == inner.sum() > 0
    assert np.all(moved[~inner] == V[~inner])  # the rim, on kept faces, stays
    # carved until the photo no longer sees past: z (1 + 2 %) >= 2
    assert np.all(moved[inner, 2] >= 2.0 / 1.02 - 1e-9) and np.all(moved[inner, 2] <= 2.0 + 1e-9)
    assert np.allclose(moved[:, :2], V[:, :2])
    unseen = (np.zeros((H, W), np.float32), K, view[2])
    assert carve_holes(V, N, faces, ~rim, rim, [unseen], 0.02)[1] == 0


def _plane_cloud(dense: float, sparse: float):
    """Oriented points on the plane z = 0, 1 x 1 m: spacing `dense` for x < 0.5, `sparse` for x >= 0.5."""
    import open3d as o3d

    pts = []
    for lo, hi, s in ((0.0, 0.5, dense), (0.5, 1.0, sparse)):
        g = np.arange(lo, hi, s) + s / 2
        xs, ys = np.meshgrid(g, np.arange(0, 1.0, s) + s / 2)
        pts.append(np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], 1))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(pts)))
    pcd.normals = o3d.utility.Vector3dVector(np.tile([0.0, 0.0, 1.0], (len(pcd.points), 1)))
    return pcd


def _area(mesh, x_lo, x_hi):
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    c = V[F].mean(1)
    a = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    inside = (c[:, 0] > x_lo) & (c[:, 0] < x_hi) & (c[:, 1] > 0.05) & (c[:, 1] < 0.95)
    return float(a[inside].sum())


def test_trim_reach_follows_the_point_spacing():
    """Sparse points (a far or grazing surface) are meshed without holes between them when the trim reach
    follows their spacing; the dense half is trimmed as before."""
    pcd = _plane_cloud(0.01, 0.05)
    fixed = poisson_mesh(pcd, 0.01, depth=7, trim_voxels=1.5, hole_fraction=0)
    spaced = poisson_mesh(pcd, 0.01, depth=7, trim_voxels=1.5, hole_fraction=0, trim_spacing=1.5)
    strip = 0.9 * 0.4  # area of the sparse half's test strip (x 0.55..0.95, y 0.05..0.95)
    assert _area(fixed, 0.55, 0.95) < 0.2 * strip  # scraps around the points
    assert _area(spaced, 0.55, 0.95) > 0.85 * strip  # closed (the lowest-density vertices still go)
    assert abs(_area(spaced, 0.05, 0.45) - _area(fixed, 0.05, 0.45)) < 0.02 * strip
    assert np.abs(np.asarray(spaced.vertices)[:, 2]).max() < 0.01


def _box_cloud(step: float, half: float = 0.15, seed: int = 0):
    """Oriented points (outward normals) on the 5 visible faces of a box standing on a floor: an open-bottom
    box [-half, half]^2 x [0, 2 half] over the floor z = 0 (1 x 1 m), with millimetre noise."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    g = np.arange(-half, half, step) + step / 2
    a, b = (m.ravel() for m in np.meshgrid(g, g))
    z = a + half  # the side faces span z in [0, 2 half]
    P, N = [np.stack([a, b, np.full(a.size, 2 * half)], 1)], [np.tile([0, 0, 1.0], (a.size, 1))]
    for axis in (0, 1):
        for sign in (-1, 1):
            p = np.zeros((a.size, 3))
            p[:, axis], p[:, 1 - axis], p[:, 2] = sign * half, b, z
            n = np.zeros(3)
            n[axis] = sign
            P.append(p), N.append(np.tile(n, (a.size, 1)))
    f = np.arange(-0.5, 0.5, step) + step / 2
    xs, ys = (m.ravel() for m in np.meshgrid(f, f))
    out = (np.abs(xs) > half) | (np.abs(ys) > half)
    P.append(np.stack([xs[out], ys[out], np.zeros(out.sum())], 1)), N.append(np.tile([0, 0, 1.0], (out.sum(), 1)))
    P = np.concatenate(P) + rng.normal(0, 0.001, (sum(len(p) for p in P), 3))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    pcd.normals = o3d.utility.Vector3dVector(np.concatenate(N))
    return pcd


def _box_edge_error(mesh, half=0.15):
    """Over the vertices near the box's top edges (within 3 cm of the top face and of a side face plane, away
    from the corners): median distance to the true box surface (top face or side faces), metres."""
    V = np.asarray(mesh.vertices)
    x, y, z = np.abs(V[:, 0]), np.abs(V[:, 1]), V[:, 2]
    near = (
        (z > 2 * half - 0.03)
        & (z < 2 * half + 0.03)
        & (np.abs(np.maximum(x, y) - half) < 0.03)
        & (np.minimum(x, y) < half - 0.04)
    )
    # distance to the box (solid [-h, h]^2 x [0, 2h]): outside part + inside part
    q = np.stack([np.maximum(x, y) - half, z - 2 * half], 1)
    d = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
    return float(np.median(np.abs(d[near])))


def test_snapping_to_the_points_sharpens_the_edges_poisson_rounds():
    """Poisson at cells of 3 voxels rounds a box's top edges; moving the vertices onto the points takes most
    of the rounding back, and keeps the flat faces where they were."""
    voxel = 0.01
    pcd = _box_cloud(voxel)
    rounded = poisson_mesh(pcd, voxel, depth=5, trim_voxels=2.0, hole_fraction=0, snap_iterations=0)
    snapped = poisson_mesh(pcd, voxel, depth=5, trim_voxels=2.0, hole_fraction=0, snap_iterations=2)
    e0, e1 = _box_edge_error(rounded), _box_edge_error(snapped)
    assert e0 > 0.002  # the rounding this fixes: about 3 mm at 3 cm cells (measured 3.2 mm)
    assert e1 < 0.3 * e0  # measured 0.3 mm
    V = np.asarray(snapped.vertices)
    top = (np.abs(V[:, 0]) < 0.08) & (np.abs(V[:, 1]) < 0.08) & (V[:, 2] > 0.2)
    assert np.abs(V[top, 2] - 0.3).max() < 0.002  # the flat top stays flat and in place (1 mm point noise)


def test_snap_moves_along_the_normal_only_onto_agreeing_points():
    from scipy.spatial import cKDTree

    from occlusar.mesh.fusion import snap_to_points

    g = np.arange(0, 0.2, 0.01)
    xs, ys = (m.ravel() for m in np.meshgrid(g, g))
    pts = np.stack([xs, ys, np.zeros(xs.size)], 1)
    normals = np.tile([0, 0, 1.0], (len(pts), 1))
    tree = cKDTree(pts)
    V = np.array([[0.1, 0.1, 0.004], [0.1, 0.1, -0.004], [0.1, 0.1, 0.015], [0.1, 0.1, 0.5]])
    N = np.array([[0, 0, 1.0], [0, 0, -1.0], [0, 0, 1.0], [0, 0, 1.0]])
    out = snap_to_points(V, N, tree, pts, normals, radius=0.02, max_step=0.01)
    assert np.allclose(out[0], [0.1, 0.1, 0.0], atol=1e-9)  # onto the plane, along its normal
    assert np.allclose(out[1], V[1])  # the board's other side: normals disagree
    assert np.allclose(out[2], [0.1, 0.1, 0.005])  # step clipped to max_step
    assert np.allclose(out[3], V[3])  # no point within the radius


def _relief_cloud(voxel: float, far: bool):
    """Oriented points on a 1.2 x 1.2 m wall with 1.5 cm deep grooves every 8 cm (z = A sin(2 pi x / P)),
    voxel-downsampled; with `far`, a few points (0.6 %) on a patch 12 m behind it (background far away)."""
    import open3d as o3d

    g = np.arange(-0.6, 0.6, voxel / 1.5)
    X, Y = np.meshgrid(g, g)
    amp, per = 0.015, 0.08
    P = np.stack([X.ravel(), Y.ravel(), amp * np.sin(2 * np.pi * X.ravel() / per)], 1)
    slope = amp * 2 * np.pi / per * np.cos(2 * np.pi * X.ravel() / per)
    N = np.stack([-slope, np.zeros_like(slope), np.ones_like(slope)], 1)
    N /= np.linalg.norm(N, axis=1)[:, None]
    if far:
        k = len(P) // 400  # about 0.6 % after downsampling: outside a robust (1-99 %) extent
        far_pts = np.c_[np.random.default_rng(0).uniform(-0.6, 0.6, (k, 2)), np.full(k, 12.0)]
        P, N = np.vstack([P, far_pts]), np.vstack([N, np.tile([0, 0, 1.0], (k, 1))])
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    pcd.normals = o3d.utility.Vector3dVector(N)
    return pcd.voxel_down_sample(voxel)


def test_poisson_cells_stay_fine_when_far_points_stretch_the_cloud():
    """Open3D's octree spans every point's bounding cube: with a far background 12 m behind a wall the depth
    must follow that cube, or the cells grow past the grooves and the relief is smoothed away."""
    from occlusar.mesh.fusion import poisson_cube, poisson_octree

    voxel = 0.015
    near, far = _relief_cloud(voxel, False), _relief_cloud(voxel, True)
    for pcd in (near, far):
        pts = np.asarray(pcd.points)
        depth, scale = poisson_octree(pts, 2 * voxel)
        assert abs(poisson_cube(pts, scale) / 2**depth - 2 * voxel) < 1e-9 and scale >= 1.1
    stats = {}
    mesh = poisson_mesh(far, voxel, trim_voxels=3.0, snap_iterations=0, stats=stats)
    assert abs(stats["poisson_cell"] - 2 * voxel) < 1e-9 and stats["points"] == len(far.points)
    V = np.asarray(mesh.vertices)
    wall = (np.abs(V[:, 0]) < 0.5) & (np.abs(V[:, 1]) < 0.5) & (np.abs(V[:, 2]) < 0.1)
    err = V[wall, 2] - 0.015 * np.sin(2 * np.pi * V[wall, 0] / 0.08)
    assert np.sqrt(np.mean(err**2)) < 0.004  # the grooves are there (a flat wall: 10.6 mm RMS)
    lo, hi = np.percentile(V[wall, 2], [2, 98])
    assert hi - lo > 0.02  # 3 cm peak to peak in the truth


def test_trim_far_is_the_reach_rule_with_the_spacing_of_the_nearest_points_only():
    """trim_far computes the point spacing only where a vertex's nearest point needs it; the verdict is that of
    the reach computed for every point (distance to the nearest point against its reach, nothing in range far)."""
    from scipy.spatial import cKDTree

    from occlusar.mesh.fusion import trim_far

    rng = np.random.default_rng(0)
    dense = rng.uniform(0, 0.5, (4000, 2))
    sparse = rng.uniform(0.5, 1.0, (300, 2))
    pts = np.concatenate([np.c_[dense, np.zeros(len(dense))], np.c_[sparse, np.zeros(len(sparse))]])
    verts = np.c_[rng.uniform(-0.2, 1.2, (3000, 2)), rng.normal(0, 0.03, 3000)]
    tree, voxel = cKDTree(pts), 0.01
    for trim_voxels, trim_spacing, max_voxels in ((1.5, 1.5, 8.0), (3.0, 0.0, 8.0), (1.0, 2.0, 4.0)):
        reach = np.full(len(pts), trim_voxels * voxel)
        if trim_spacing > 0:
            spacing = tree.query(pts, k=5)[0][:, -1]
            reach = np.clip(trim_spacing * spacing, trim_voxels * voxel, max(max_voxels, trim_voxels) * voxel)
        dist, nn = tree.query(verts)
        expected = dist > reach[nn]
        got = trim_far(tree, pts, verts, voxel, trim_voxels, trim_spacing, max_voxels)
        assert got.dtype == bool and np.array_equal(got, expected)
        assert 0 < expected.sum() < len(verts)


def test_poisson_cell_widens_only_where_the_mesh_would_exceed_the_cap_by_far():
    from occlusar.mesh.fusion import (
        POISSON_FACES_OVER_CAP,
        POISSON_FACES_PER_CELL,
        POISSON_MAX_CELL_VOXELS,
        poisson_cell_voxels,
    )

    pcd = _plane_cloud(0.01, 0.01)  # 100 x 100 points at 1 cm: 50 x 50 cells of 2 voxels
    pts, voxel = np.asarray(pcd.points), 0.01
    cell, predicted = poisson_cell_voxels(pts, voxel, 0)
    assert (cell, predicted) == (2.0, 0)  # no cap: 2 voxels
    cell, predicted = poisson_cell_voxels(pts, voxel, 300_000)
    assert cell == 2.0 and predicted == int(POISSON_FACES_PER_CELL * 2500)
    cap = int(predicted / POISSON_FACES_OVER_CAP / 1.1**2)  # 1.1x the cell brings it down to the cap's share
    assert np.isclose(poisson_cell_voxels(pts, voxel, cap)[0], 2.2, atol=1e-3)
    assert poisson_cell_voxels(pts, voxel, 100)[0] == POISSON_MAX_CELL_VOXELS
    st_cap, st_free = {}, {}
    few = poisson_mesh(pcd, voxel, trim_voxels=1.5, hole_fraction=0, max_faces=100, stats=st_cap)
    many = poisson_mesh(pcd, voxel, trim_voxels=1.5, hole_fraction=0, stats=st_free)
    assert st_free["poisson_cell_voxels"] == 2.0 and np.isclose(st_free["poisson_cell"], 2 * voxel)
    assert np.isclose(st_cap["poisson_cell"], POISSON_MAX_CELL_VOXELS * voxel)
    assert len(few.triangles) < len(many.triangles)
