"""Fusion of depth maps into a triangle mesh: fused oriented points, screened Poisson with trimming (distance
to the points and low density) and the vertices snapped back onto the points (`snap_to_points`: Poisson rounds
edges, which moves occlusion silhouettes). TSDF fusion is the RGB-D path's (`rgbd.tsdf`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable

import numpy as np

from ..dense.filtering import backproject
from .open3d_import import open3d

log = logging.getLogger(__name__)


def auto_voxel_size(depths: Iterable[np.ndarray], focal_px: float, voxel_px: float) -> float:
    """Voxel edge (world units) matching `voxel_px` pixels of footprint at the median observed depth."""
    meds = [np.median(d[d > 0]) for d in depths if np.any(d > 0)]
    if not meds:
        return 0.0
    return float(np.median(meds) / focal_px * voxel_px)


def fused_points(frames, normals, voxel_size: float, stride: int = 1):
    """Oriented, coloured world points of all frames, voxel-downsampled: open3d.geometry.PointCloud.

    frames : (depth (H, W) float32 0 = unknown, rgb (H, W, 3) uint8 or None, K (3, 3) index convention,
    cam_from_world (4, 4)) per view; normals : per frame (H, W, 3) camera-frame normals (0 = unknown); every
    `stride`-th pixel in both directions is used (overlapping views keep the cloud dense).
    """
    o3d = open3d()

    P, N, C = [], [], []
    S = np.diag([1.0 / stride, 1.0 / stride, 1.0])
    for (depth, rgb, K, cam_from_world), nc in zip(frames, normals):
        if stride > 1:  # pixel (u, v) of the subsampled grid is pixel (stride u, stride v): K' = S K
            depth, nc, K = depth[::stride, ::stride], nc[::stride, ::stride], S @ K
            rgb = None if rgb is None else rgb[::stride, ::stride]
        X, idx = backproject(depth, K, cam_from_world)
        n = nc.reshape(-1, 3)[idx].astype(np.float64) @ cam_from_world[:3, :3]  # camera -> world: R^T n
        ok = np.linalg.norm(n, axis=1) > 0.5
        P.append(X[ok])
        N.append(n[ok])
        C.append(rgb.reshape(-1, 3)[idx][ok] / 255.0 if rgb is not None else np.full((ok.sum(), 3), 0.7))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(P)))
    pcd.normals = o3d.utility.Vector3dVector(np.concatenate(N))
    pcd.colors = o3d.utility.Vector3dVector(np.concatenate(C))
    return pcd.voxel_down_sample(voxel_size)


POISSON_MAX_DEPTH = 12
"""Deepest octree poisson_octree picks (the octree is adaptive: time and memory follow the points, not the
cube, but a few stray points thousands of cells away would still ask for more levels than help)."""
POISSON_SCALE = 1.1
"""Open3D's default `scale`: the cube its octree divides is this x the largest side of the points' box."""


def poisson_cube(points: np.ndarray, scale: float = POISSON_SCALE) -> float:
    """Edge of the cube Open3D's Poisson octree spans: the largest side of the bounding box of all points
    (N, 3), far ones included, x `scale`."""
    return float(np.max(points.max(0) - points.min(0))) * scale


def poisson_octree(points: np.ndarray, cell: float, max_depth: int = POISSON_MAX_DEPTH) -> tuple[int, float]:
    """(depth, scale) for Open3D's Poisson that make its cells `cell` wide: the depth whose cells in the
    default cube are no wider than `cell`, and the cube widened (scale >= POISSON_SCALE) to make them exactly
    `cell` (coarser only at max_depth).

    The cube is the whole cloud's box: a depth from a robust extent (1-99 % of the points) came out a level
    or more too low when far background points stretch the box (cells 1.5-3x coarser than asked), and a
    depth alone can only hit the asked cell within a factor of 2."""
    side = max(poisson_cube(points, 1.0), 1e-12)
    depth = int(np.clip(np.ceil(np.log2(max(side * POISSON_SCALE / cell, 2.0))), 6, max_depth))
    return depth, max(cell * 2**depth / side, POISSON_SCALE)


POISSON_CELL_VOXELS = 2.0
"""Poisson's cell in voxels of the fused points: no loss against 1 voxel, and faster."""
POISSON_FACES_PER_CELL = 2.2
"""Faces screened Poisson makes per occupied cell of its finest level (the fused cloud counted on a grid of
the cell's size): 2.16 on the 100-photo scaling room and the synthetic seed 0, 2.5 with thin furniture
(both sides), 1.45 on the 300-photo room (more views: a thicker shell of points fills more cells)."""
POISSON_FACES_OVER_CAP = 1.4
"""The face count Poisson is asked for at most, as a multiple of the decimation cap: quadric decimation
spends the cap where the shape needs it, so a finer Poisson mesh than this only costs (its time, the
trim's and the decimation's)."""
POISSON_MAX_CELL_VOXELS = 2.3
"""The coarsest cell the cap may ask for: at 2.3 voxels the 100-photo scaling room's mesh was as accurate
against the truth as at 2 (precision at 2 cm 0.3 points lower), at 2.6 its kept holes bulged more (0.7 lower)."""


def poisson_cell_voxels(points: np.ndarray, voxel_size: float, max_faces: int = 0) -> tuple[float, int]:
    """(cell in voxels, predicted faces at POISSON_CELL_VOXELS): POISSON_CELL_VOXELS, widened where the
    cloud (N, 3) would give Poisson more than POISSON_FACES_OVER_CAP x `max_faces` faces (0 = no cap): the
    face count falls with the square of the cell, up to POISSON_MAX_CELL_VOXELS."""
    cell = POISSON_CELL_VOXELS * voxel_size
    if max_faces <= 0 or len(points) == 0 or not cell > 0:
        return POISSON_CELL_VOXELS, 0
    ijk = np.floor((points - points.min(0)) / cell).astype(np.int64)
    occupied = len(np.unique(np.ravel_multi_index(ijk.T, tuple(ijk.max(0) + 1))))
    predicted = int(POISSON_FACES_PER_CELL * occupied)
    grow = np.sqrt(predicted / (POISSON_FACES_OVER_CAP * max_faces))
    return float(np.clip(POISSON_CELL_VOXELS * grow, POISSON_CELL_VOXELS, POISSON_MAX_CELL_VOXELS)), predicted


def poisson_depth_for(points: np.ndarray, cell: float, max_depth: int = POISSON_MAX_DEPTH) -> int:
    """The octree depth of `poisson_octree`."""
    return poisson_octree(points, cell, max_depth)[0]


def poisson_mesh(
    pcd,
    voxel_size: float,
    depth: int = 0,
    trim_voxels: float = 2.0,
    density_quantile: float = 0.02,
    hole_fraction: float = 0.02,
    trim_spacing: float = 0.0,
    max_trim_voxels: float = 8.0,
    snap_iterations: int = 2,
    stats: dict | None = None,
    views=None,
    carve_steps: int = 12,
    max_faces: int = 0,
):
    """Screened Poisson surface of an oriented cloud, trimmed to within `trim_voxels` voxels of the points
    and above the `density_quantile` of vertex densities; open3d.geometry.TriangleMesh with colours.
    `depth` 0: cells of 2 voxels (poisson_octree), or coarser where the mesh would exceed the decimation cap
    `max_faces` by far (`poisson_cell_voxels`; 0 = no cap).

    With `trim_spacing` > 0 the reach grows where the points are sparse: a vertex is kept within
    trim_spacing x the local point spacing (distance of its nearest point to that point's 4th neighbour),
    at most `max_trim_voxels` voxels. A depth-map pixel covers several voxels of a far surface or of one
    seen at a grazing angle, so there a fixed reach cuts the surface into scraps around the points.

    Holes are kept: a connected patch of trimmed faces that borders kept faces and has at most
    `hole_fraction` x the kept faces is the Poisson surface spanning a gap the points leave inside a
    surface (typically an object's side that the photos see only at grazing angles), not the surface
    Poisson extrapolates beyond the data, which is one large patch around the whole scene.

    With `views` (per photo (depth (H, W) 0 = unknown, K (3, 3) index convention, cam_from_world (4, 4)); the
    fused frames' first, third and fourth items), the holes' inner vertices are carved (`carve_holes`, at most
    `carve_steps` voxels inward): where Poisson bridges a gap between two objects or bulges past an object's
    side, the photos see the surface behind through the kept hole, and it hid what stands behind the gap.

    Last, `snap_iterations` rounds of `snap_to_points` (within 2 voxels, steps of at most 1 voxel) move the
    kept vertices back onto the points, sharpening the edges Poisson rounds (0 = off)."""
    o3d = open3d()
    from scipy.spatial import cKDTree

    pts = np.asarray(pcd.points)
    scale = POISSON_SCALE
    if not depth:
        cell_voxels, predicted = poisson_cell_voxels(pts, voxel_size, max_faces)
        depth, scale = poisson_octree(pts, cell_voxels * voxel_size)
        if stats is not None:
            stats.update(poisson_cell_voxels=round(cell_voxels, 3), faces_predicted=predicted)
    t0 = time.perf_counter()
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=depth, scale=scale, n_threads=1)
    t1 = time.perf_counter()
    if stats is not None:  # Open3D's octree spans the whole cloud's bounding cube x 1.1
        cell = poisson_cube(pts, scale) / 2**depth
        stats.update(poisson_depth=depth, poisson_cell=cell, points=len(pts), faces_poisson=len(mesh.triangles))
    dens = np.asarray(dens)
    tree = cKDTree(pts)
    far = trim_far(tree, pts, np.asarray(mesh.vertices), voxel_size, trim_voxels, trim_spacing, max_trim_voxels)
    bad = far | (dens < np.quantile(dens, density_quantile))
    faces = np.asarray(mesh.triangles)
    if hole_fraction > 0 and len(faces):
        keep_face = ~trimmed_faces_to_keep_as_holes(faces, bad[faces].any(axis=1), hole_fraction)
        n_holes = int((~keep_face).sum())
        if views and carve_steps > 0 and n_holes:
            mesh.compute_vertex_normals()
            V, moved = carve_holes(
                np.asarray(mesh.vertices),
                np.asarray(mesh.vertex_normals),
                faces,
                ~keep_face,
                ~bad[faces].any(axis=1),
                views,
                voxel_size,
                carve_steps,
            )
            mesh.vertices = o3d.utility.Vector3dVector(V)
            if stats is not None:
                stats.update(hole_vertices_carved=moved)
        # faces to drop: trimmed and not a hole; vertices used only by them go
        drop = bad[faces].any(axis=1) & keep_face
        mesh.remove_triangles_by_mask(drop)
        mesh.remove_unreferenced_vertices()
        log.debug("poisson depth %d: %d faces after trimming (%d in holes kept)", depth, len(mesh.triangles), n_holes)
    else:
        mesh.remove_vertices_by_mask(bad)
        log.debug("poisson depth %d: %d faces after trimming", depth, len(mesh.triangles))
    t2 = time.perf_counter()
    normals = np.asarray(pcd.normals)
    for _ in range(snap_iterations if len(mesh.triangles) and len(normals) == len(pts) else 0):
        mesh.compute_vertex_normals()
        V = snap_to_points(
            np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals), tree, pts, normals, 2 * voxel_size, voxel_size
        )
        mesh.vertices = o3d.utility.Vector3dVector(V)
    if stats is not None:
        stats.update(poisson_s=round(t1 - t0, 2), trim_s=round(t2 - t1, 2), snap_s=round(time.perf_counter() - t2, 2))
    return mesh


def trim_far(tree, points, vertices, voxel_size, trim_voxels, trim_spacing, max_trim_voxels) -> np.ndarray:
    """Bool (V,): vertices farther from their nearest point (of `points`, in cKDTree `tree`) than that point's
    reach: `trim_voxels` voxels, or `trim_spacing` x its spacing (distance to its 4th neighbour) where that is
    more, at most `max_trim_voxels` voxels.

    The spacing is computed only for the points nearest to some vertex within the largest reach: the others
    decide nothing (a vertex beyond every reach is far whatever the spacing)."""
    lo = trim_voxels * voxel_size
    hi = max(max_trim_voxels, trim_voxels) * voxel_size if trim_spacing > 0 else lo
    dist, nn = tree.query(vertices, distance_upper_bound=hi, workers=-1)  # workers: the queries run on every core
    near = nn < len(points)  # nn == len(points) where nothing is within the bound: far
    far = ~near
    if trim_spacing > 0 and len(points) > 5:
        used, inv = np.unique(nn[near], return_inverse=True)
        spacing = tree.query(points[used], k=5, workers=-1)[0][:, -1]
        far[near] = dist[near] > np.clip(trim_spacing * spacing, lo, hi)[inv]
    else:
        far[near] = dist[near] > lo
    return far


def snap_to_points(
    vertices: np.ndarray,
    vertex_normals: np.ndarray,
    tree,
    points: np.ndarray,
    point_normals: np.ndarray,
    radius: float,
    max_step: float,
    k: int = 8,
    min_normal_dot: float = 0.5,
) -> np.ndarray:
    """Vertices (V, 3) moved along their normals onto the oriented points they approximate.

    vertices, vertex_normals : (V, 3) mesh vertices and unit normals; tree : scipy cKDTree of points (P, 3);
    point_normals : (P, 3). Each vertex moves by the weighted mean of n . (p - v) over its `k` nearest points
    within `radius` whose normals agree with its own (dot >= `min_normal_dot`: a thin board's far side does
    not pull), Gaussian weights of sigma radius / 2, the step clipped to `max_step`. Screened Poisson at
    cells of a few voxels rounds convex edges inward and fills concave corners outward by about half a
    cell; seen from a camera, both move an occluding silhouette. The points keep the corner, so moving
    each vertex onto their local surface takes the rounding back, while averaging several points keeps
    their noise out of the flat parts. Vertices with no agreeing point stay.
    """
    d, idx = tree.query(vertices, k=k, distance_upper_bound=radius, workers=-1)
    ok = idx < len(points)
    idx = np.where(ok, idx, 0)
    diff = points[idx] - vertices[:, None, :]  # (V, k, 3)
    along = np.einsum("vkc,vc->vk", diff, vertex_normals)
    agree = np.einsum("vkc,vc->vk", point_normals[idx], vertex_normals) >= min_normal_dot
    w = np.where(ok & agree, np.exp(-2.0 * (np.where(ok, d, 0) / radius) ** 2), 0.0)
    wsum = w.sum(1)
    step = np.where(wsum > 0, (w * along).sum(1) / np.maximum(wsum, 1e-12), 0.0)
    return vertices + np.clip(step, -max_step, max_step)[:, None] * vertex_normals


def trimmed_faces_to_keep_as_holes(faces: np.ndarray, trimmed: np.ndarray, hole_fraction: float) -> np.ndarray:
    """Bool (F,): trimmed faces in edge-connected patches that touch kept faces and are small (holes).

    faces (F, 3) int, trimmed (F,) bool. A patch is small when it has at most `hole_fraction` x the number
    of kept (untrimmed) faces.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    F = len(faces)
    out = np.zeros(F, bool)
    if not trimmed.any() or trimmed.all():
        return out
    # face adjacency through shared edges: sort each edge's vertex pair, group equal edges
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    f_of_e = np.repeat(np.arange(F), 3)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e, f_of_e = e[order], f_of_e[order]
    same = np.all(e[1:] == e[:-1], axis=1)
    a, b = f_of_e[:-1][same], f_of_e[1:][same]
    both = trimmed[a] & trimmed[b]
    idx = np.flatnonzero(trimmed)
    pos = np.full(F, -1)
    pos[idx] = np.arange(len(idx))
    g = coo_matrix((np.ones(both.sum()), (pos[a[both]], pos[b[both]])), shape=(len(idx), len(idx)))
    n, label = connected_components(g, directed=False)
    size = np.bincount(label, minlength=n)
    touches = np.zeros(n, bool)  # patch borders a kept face
    mixed = trimmed[a] != trimmed[b]
    tf = np.where(trimmed[a[mixed]], a[mixed], b[mixed])
    touches[label[pos[tf]]] = True
    small = size <= hole_fraction * (F - len(idx))
    out[idx] = (touches & small)[label]
    return out


CARVE_TOL = 0.02
"""A photo sees past a point when its depth there is farther than the point's by more than this (relative;
twice the depth stages' 1 % agreement, `pair_agreement`): the depth maps' own noise and a point a voxel or
two off the surface it stands for do not count (1 % moved more vertices for the same ray-cast occlusion on
layout 33 and seed 0, carving without the spread)."""


def seen_past(points: np.ndarray, views, tol: float = CARVE_TOL) -> np.ndarray:
    """Bool (N,): some view's depth at the projection of each point (N, 3) is known and farther than the
    point's own depth by more than `tol` (relative): that photo sees a surface behind the point, through it.

    views : (depth (H, W) 0 = unknown, K (3, 3) index convention, cam_from_world (4, 4)) per photo. The
    nearest pixel only: a test over the pixels around it never fired at the gaps (the depth maps leave
    object edges unknown), and unknown depth is no evidence."""
    past = np.zeros(len(points), bool)
    for depth, K, cam_from_world in views:
        h, w = depth.shape
        X = points @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
        z = X[:, 2]
        front = z > 1e-9
        zs = np.where(front, z, 1.0)
        u = np.rint(K[0, 0] * X[:, 0] / zs + K[0, 2])
        v = np.rint(K[1, 1] * X[:, 1] / zs + K[1, 2])
        ok = front & (u >= 0) & (v >= 0) & (u < w) & (v < h)
        d = np.zeros(len(points))
        d[ok] = depth[v[ok].astype(int), u[ok].astype(int)]
        past |= ok & (d > z * (1 + tol))
    return past


def carve_holes(
    vertices: np.ndarray,
    vertex_normals: np.ndarray,
    faces: np.ndarray,
    hole: np.ndarray,
    kept: np.ndarray,
    views,
    voxel_size: float,
    max_steps: int = 12,
    spread: int = 2,
    tol: float = CARVE_TOL,
) -> tuple[np.ndarray, int]:
    """Vertices (V, 3) with the hole patches' inner vertices moved inward, onto what the photos see as empty;
    and how many moved.

    faces (F, 3); hole (F,) bool: the trimmed faces kept as holes; kept (F,) bool: the untrimmed faces (their
    vertices stay, the patches' rims with them). Each step moves every inner vertex that some photo sees
    past (`seen_past`) one voxel against its normal, then `spread` rounds give each inner vertex at least
    the mean inward move of its neighbours (the vertices beside a carved one, which no photo happens to see
    past, follow instead of standing up as spikes), at most `max_steps` voxels in all.

    A hole is kept because Poisson's surface over a gap in the points is usually the object's unseen side
    (cutting it opens the object: the video sees through it). But where Poisson bridges the gap between two
    objects, or bulges several voxels past a side seen only at grazing angles, the photos see the wall or
    floor behind through it; the kept surface then hides whatever is placed behind the gap. Moving it until
    no photo sees past it leaves it closed but at the boundary of the space the photos saw empty: the
    nearest the photos allow to the true side (generator layout 33, gap between a box and a cylinder; seed
    0, a box's side 5 cm out)."""
    from scipy.sparse import coo_matrix

    V = np.array(vertices, dtype=np.float64, copy=True)
    inner = np.unique(faces[hole])
    on_kept = np.zeros(len(V), bool)
    on_kept[faces[kept].ravel()] = True
    free = ~on_kept[inner]
    if not free.any() or not len(views):
        return V, 0
    pos = np.full(len(V), -1)
    pos[inner] = np.arange(len(inner))
    e = pos[faces[hole][:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)]
    A = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(inner), len(inner))).tocsr()
    A = ((A + A.T) > 0).astype(np.float64)
    deg = np.maximum(np.asarray(A.sum(1)).ravel(), 1.0)
    P0, N = V[inner], vertex_normals[inner]
    s = np.zeros(len(inner))  # inward move in voxels; the rim (on kept faces) stays at 0
    for _ in range(max_steps):
        past = free & (s < max_steps) & seen_past(P0 - (s * voxel_size)[:, None] * N, views, tol)
        if not past.any():
            break
        s[past] += 1.0
        for _ in range(spread):
            s = np.where(free, np.minimum(np.maximum(s, A @ s / deg), max_steps), 0.0)
    V[inner] = P0 - (s * voxel_size)[:, None] * N
    return V, int((s > 0).sum())
