"""Stage `mesh`: fuse the filtered depth maps depth_filter recorded into WORKSPACE/mesh/scene.ply and scene.obj
(scene frame)."""

from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import replace, scratch_dir, write_failed
from ..console import progress
from ..dense.depth import load_depth, load_image
from ..dense.views import DenseView
from ..errors import InputError, StageFailed
from ..workspace import Workspace
from .filtering import filter_mesh
from .fusion import auto_voxel_size, fused_points, poisson_mesh
from .open3d_import import open3d
from .scene_obj import write_obj

log = logging.getLogger(__name__)

STAGE = "mesh"
UPSTREAM = ("depth_filter",)


@dataclass(frozen=True)
class MeshConfig:
    """Options of fusion and mesh filtering."""

    poisson_depth: int = 0
    """Poisson octree depth (0 = cells of 2 voxels over the scene extent, up to 2.3 where the mesh would exceed
    max_faces by far)."""
    point_stride: int = 2
    """Use every n-th pixel of each depth map (the views overlap, so 2 loses nothing)."""
    trim_voxels: float = 1.5
    """Faces farther than this many voxels (x point_stride) from the fused points are cut."""
    hole_fraction: float = 0.02
    """A trimmed patch bordered by kept surface and at most this fraction of its faces is kept (a hole
    the points leave, e.g. an object's side seen only at grazing angles); 0 = cut every trimmed face."""
    trim_spacing: float = 1.5
    """Where the fused points are sparser than the voxels (far or grazing surfaces), faces within this
    many local point spacings of the points are kept too (at most 8 voxels); 0 = the fixed reach only."""
    carve_steps: int = 12
    """Holes kept in the surface are carved inward, one voxel a step and at most this many, where a photo
    sees past them (a gap Poisson bridges between two objects); 0 = off."""
    snap_iterations: int = 2
    """Rounds of moving each vertex along its normal onto the nearby fused points (Poisson rounds
    edges off, which moves occlusion silhouettes); 0 = none."""
    voxel_px: float = 1.5
    """Voxel edge (the points' downsampling grid, Poisson's cell scale) in pixels of footprint at the median
    depth (ignored when voxel_size > 0)."""
    voxel_size: float = 0.0
    """Voxel edge in world units (0 = from voxel_px)."""
    long_edge_factor: float = 4.0
    """Triangles with an edge longer than this x the median edge are removed."""
    min_component_fraction: float = 0.05
    """Connected components smaller than this fraction of the largest are removed (floaters)."""
    smooth_iterations: int = 2
    """Taubin smoothing iterations (0 = none)."""
    max_faces: int = 300_000
    """Decimate to at most this many triangles (0 = keep all)."""
    colors: bool = True
    """Vertex colours from the images."""


@dataclass(frozen=True)
class MeshResult:
    """Paths of the exported mesh and its stats."""

    ply: Path
    obj: Path
    stats: dict
    skipped: bool


def _depth_files(ws: Workspace) -> dict[str, Path]:
    """{image name: filtered depth file} as the depth_filter stage recorded them."""
    return dict(sorted(ws.output("depth_filter", "depth", "meshing").items()))


MESH_KEYS = ("depth", "normals", "K", "cam_from_world")
"""The arrays of a filtered depth file the stage reads (each is decompressed when read: read once, and
not the confidence)."""


def _frames(ws: Workspace, files: dict[str, Path], colors: bool):
    """Per view, in the files' order: ((depth (H, W), rgb (H, W, 3) uint8 or None, K (3, 3), cam_from_world
    (4, 4)), camera-frame normals (H, W, 3) float32), each depth file read once. Read on two threads: zlib's
    decompression and OpenCV's decoding release the GIL."""

    def one(item):
        name, path = item
        z = load_depth(path, MESH_KEYS)
        rgb = None
        if colors:
            h, w = z["depth"].shape
            rgb = load_image(ws, DenseView(name, z["K"], z["cam_from_world"], w, h, 1.0), grey=False)
        return (z["depth"], rgb, z["K"], z["cam_from_world"]), z["normals"].astype(np.float32)

    with ThreadPoolExecutor(2, thread_name_prefix="mesh-load") as pool:
        yield from pool.map(one, files.items())


def write_mesh(mesh, ply: Path, obj: Path) -> None:
    """Write the mesh as binary PLY and OBJ (vertex colours), each atomically."""
    o3d = open3d()

    for path in (ply, obj):
        # write under the final name in a scratch folder (the OBJ header records the name), then rename
        with scratch_dir(path.parent, path.name) as tmp_dir:
            tmp = tmp_dir / path.name
            if path == obj:  # Open3D's bytes, without its flush after every line (scene_obj.py)
                ok = write_obj(mesh, tmp)
            else:
                ok = o3d.io.write_triangle_mesh(
                    str(tmp),
                    mesh,
                    write_ascii=False,
                    write_vertex_normals=True,
                    write_vertex_colors=True,
                    print_progress=False,
                )
            if not ok:
                raise write_failed(path)
            replace(tmp, path)


def run_mesh(ws: Workspace, cfg: MeshConfig, force: bool = False) -> MeshResult:
    """Fuse, filter and export the scene mesh."""
    with ws.run_stage(STAGE, cfg, upstream=UPSTREAM, force=force) as st:
        if st.skipped:
            return MeshResult(ws.scene_ply, ws.scene_obj, st.record.stats, True)
        files = _depth_files(ws)
        loaded = list(progress(_frames(ws, files, cfg.colors), total=len(files), desc="loading depth", unit="view"))
        frames, normals = [f for f, _ in loaded], [n for _, n in loaded]
        if not frames:
            raise InputError("the depth filter stage recorded no depth maps: nothing to mesh")
        focal = float(np.median([f[2][0, 0] for f in frames]))
        voxel = cfg.voxel_size or auto_voxel_size([f[0] for f in frames], focal, cfg.voxel_px)
        if voxel <= 0:
            raise StageFailed("the filtered depth maps are empty: nothing to mesh")
        cloud = fused_points(frames, normals, voxel, cfg.point_stride)
        mesh = poisson_mesh(
            cloud,
            voxel,
            cfg.poisson_depth,
            cfg.trim_voxels * cfg.point_stride,
            hole_fraction=cfg.hole_fraction,
            trim_spacing=cfg.trim_spacing,
            snap_iterations=cfg.snap_iterations,
            stats=(fusion_stats := {}),
            views=[(f[0], f[2], f[3]) for f in frames],
            carve_steps=cfg.carve_steps,
            max_faces=cfg.max_faces,
        )
        if len(mesh.triangles) == 0:
            raise StageFailed("Poisson meshing of the fused points produced an empty mesh (too few points?)")
        mesh, stats = filter_mesh(
            mesh, cfg.long_edge_factor, cfg.min_component_fraction, cfg.smooth_iterations, cfg.max_faces
        )
        o3d = open3d()

        if cfg.colors:
            mesh.vertex_colors = o3d.utility.Vector3dVector(np.clip(np.asarray(mesh.vertex_colors), 0.0, 1.0))
        else:
            mesh.vertex_colors = o3d.utility.Vector3dVector()
        mesh.triangle_normals = o3d.utility.Vector3dVector()  # OBJ cannot store them; vertex normals stay
        ws.mesh_dir.mkdir(parents=True, exist_ok=True)
        write_mesh(mesh, ws.scene_ply, ws.scene_obj)
        stats.update(voxel_size=voxel, views=len(frames), **fusion_stats)
        st.outputs = {"ply": ws.scene_ply, "obj": ws.scene_obj}
        st.stats = stats
    return MeshResult(ws.scene_ply, ws.scene_obj, st.record.stats, False)
