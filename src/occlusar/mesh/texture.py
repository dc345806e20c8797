"""Stage `texture`: the filtered scene mesh with a photographic texture, WORKSPACE/mesh/scene_textured.obj +
.mtl + one image per texture page (scene frame, like scene.ply).

Steps: a z-buffer of the mesh per undistorted photo (visibility) and the faces' colours in it (consistency),
independent per photo (`texture_views`: threads of this process, or one Dask task per photo); one photo per face
by resolution with label smoothing (`view_selection`), patches of same-photo faces cut from their photo and packed into pages of at most
`page_size` texels (`atlas`), an additive colour correction that levels the seams between patches
(`seam_levelling`), then OBJ/MTL/JPEG written each under a temporary name and renamed, the OBJ last.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..atomic import atomic_path, write_failed
from ..dense.depth import load_image, undistorted_views
from ..errors import InputError, StageFailed
from ..executors import Executor, cpu_count
from ..workspace import Workspace
from . import texture_views
from .atlas import Atlas, build_atlas
from .raster import bilinear_rgb, fill_triangles, grow
from .seam_levelling import seam_offsets
from .texture_config import TextureConfig
from .texture_views import ViewTests, view_tests_here
from .view_selection import drop_inconsistent, project_vertices, select_labels

log = logging.getLogger(__name__)

STAGE = "texture"
UPSTREAM = ("mesh", "undistort")

DISTRIBUTE_FROM = 2_000_000
"""Faces x views from which a Dask executor given to the stage gets the per-view tests as tasks (below, the
whole test takes about a second here, less than a task's reading of the mesh and its photo would add; an
estimate, not measured on a cluster)."""
LOCAL_DISTRIBUTE_FROM = float("inf")
"""The same for a local process pool: never, by default. The rasterisers release the GIL, so threads of this
process share the mesh and photos and test the views in parallel for free, where pool workers each read the
mesh, the model and their photos again and send their results back through files (measured with
benchmarks/texture_executor.py: more CPU seconds and no shorter wall time at 66k x 11 and 234k x 24)."""


@dataclass(frozen=True)
class TextureResult:
    """Paths of the textured OBJ, its MTL and texture pages, and the stage's stats."""

    obj: Path
    mtl: Path
    textures: list
    stats: dict
    skipped: bool


@dataclass(frozen=True)
class TexturedMesh:
    """What the stage computes before writing: mesh, atlas and page images.

    vertices : (N, 3) float64 world; normals : (N, 3) float32; faces : (F, 3) int64; labels : (F,) photo
    index per face (-1 none); pages : [(H, W, 3) uint8 RGB].
    """

    vertices: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    labels: np.ndarray
    atlas: Atlas
    pages: list
    stats: dict


def bake_pages(
    atlas: Atlas,
    images: list[np.ndarray],
    offsets: np.ndarray | None,
    fill_colour: np.ndarray,
    pad: int,
    threads: int = 1,
) -> list[np.ndarray]:
    """Texture pages: each patch's photo crop copied to its place, plus the interpolated seam offsets.

    images : [(h, w, 3) uint8 RGB] per view; offsets : (T, 3) float32 per vt or None; fill_colour : (3,)
    colour of the untextured block. The pages are levelled independently, on `threads` threads.
    """
    pages = [np.zeros((h, w, 3), np.uint8) for w, h in atlas.page_sizes]
    for p, label in enumerate(atlas.patch_label):
        x0, y0, w, h = atlas.patch_rect[p]
        ox, oy = atlas.patch_offset[p]
        dst = pages[atlas.patch_page[p]][oy : oy + h, ox : ox + w]
        dst[:] = images[label][y0 : y0 + h, x0 : x0 + w] if label >= 0 else np.uint8(fill_colour)
    if offsets is None:
        return pages
    face_page = atlas.face_page

    def level(k: int) -> np.ndarray:
        page = pages[k]
        sel = atlas.corner_vt[face_page == k]
        corr = np.zeros(page.shape, np.float32)
        mask = np.zeros(page.shape[:2], np.uint8)
        fill_triangles(atlas.vt_page_xy, sel, offsets, corr, mask)
        grow(corr, mask, pad + 1)
        return np.clip(page.astype(np.float32) + corr + 0.5, 0, 255).astype(np.uint8)

    if threads > 1 and len(pages) > 1:  # the rasterisers release the GIL
        with ThreadPoolExecutor(threads) as pool:
            return list(pool.map(level, range(len(pages))))
    return [level(k) for k in range(len(pages))]


def texture_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    views: list,
    images: list[np.ndarray],
    cfg: TextureConfig,
    vertex_colours: np.ndarray | None = None,
    tests: ViewTests | None = None,
    threads: int = 1,
) -> TexturedMesh:
    """Texture a mesh from posed photos (no disk): visibility, labels, atlas, seam levelling, pages.

    vertices : (N, 3) world frame; faces : (F, 3); views : [DenseView] with images [(h, w, 3) uint8 RGB]
    of their size; vertex_colours : (N, 3) uint8 or None, for the colour of faces no photo sees; tests :
    the per-view depth tests and colours when computed elsewhere (`texture_views`), else computed here on
    `threads` threads.
    """
    import trimesh

    t = {"start": time.perf_counter()}
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    tm = trimesh.Trimesh(vertices, faces, process=False)
    adjacency = np.asarray(tm.face_adjacency, np.int64).reshape(-1, 2)
    if tests is None:
        tests = view_tests_here(vertices, faces, views, images, cfg, threads)
    visible, inside = tests.visible, tests.inside
    if cfg.consistency_threshold > 0:
        visible = drop_inconsistent(visible, tests.colours, cfg.consistency_threshold)
    t["visibility"] = time.perf_counter()
    labels = select_labels(visible, inside, adjacency, cfg.smoothness, cfg.iterations)
    t["labels"] = time.perf_counter()
    atlas = build_atlas(vertices, faces, labels, adjacency, views, cfg.pad, cfg.page_size)
    t["atlas"] = time.perf_counter()
    offsets = None
    if cfg.level_seams and len(views) > 1:
        colours = np.zeros((len(atlas.vt_vertex), 3), np.float32)
        vt_label = atlas.patch_label[atlas.vt_patch]
        blurred = [cv2.GaussianBlur(img, (0, 0), 1.5) for img in images]  # a vertex's colour, not a pixel's
        for li, img in enumerate(blurred):
            sel = np.flatnonzero(vt_label == li)
            if len(sel):
                colours[sel] = bilinear_rgb(img, atlas.vt_view_xy[sel])
        consensus = None
        if cfg.consensus_weight > 0:
            consensus = vertex_consensus(vertices, faces, visible, views, blurred)[atlas.vt_vertex]
        offsets = seam_offsets(
            atlas, colours, cfg.level_smoothness, consensus=consensus, consensus_weight=cfg.consensus_weight
        )
    t["levelling"] = time.perf_counter()
    untextured = labels < 0
    fill = np.full(3, 128.0)
    if vertex_colours is not None and untextured.any():
        fill = np.asarray(vertex_colours, np.float64)[faces[untextured]].reshape(-1, 3).mean(0)
    pages = bake_pages(atlas, images, offsets, fill, cfg.pad, threads)
    t["bake"] = time.perf_counter()
    stats = {
        "faces": len(faces),
        "patches": int(len(atlas.patch_label) - 1),
        "pages": len(pages),
        "page_sizes": [list(s) for s in atlas.page_sizes],
        "texels_used": int((atlas.patch_rect[:, 2] * atlas.patch_rect[:, 3]).sum()),
        "faces_visible_fraction": round(float((visible.max(1) > 0).mean()), 4),
        "faces_untextured": int(untextured.sum()),
        "seam_offset_mean_abs": round(float(np.abs(offsets).mean()), 3) if offsets is not None else 0.0,
        "views_used": int(len(np.unique(labels[labels >= 0]))),
    }
    names = list(t)
    stats["times_s"] = {n: round(t[n] - t[p], 3) for p, n in zip(names, names[1:])}
    normals = np.asarray(tm.vertex_normals, np.float32)
    return TexturedMesh(vertices, normals, faces, labels, atlas, pages, stats)


def vertex_consensus(
    vertices: np.ndarray, faces: np.ndarray, visible: np.ndarray, views: list, blurred: list
) -> np.ndarray:
    """(N, 3) float64: each vertex's mean colour over the photos that see one of its faces (NaN where none).

    vertices : (N, 3) world; faces : (F, 3); visible : (F, L) > 0 where a view sees a face (after the
    consistency check); blurred : per view the (h, w, 3) photo blurred as the levelling's own samples, so
    that with equal exposures the consensus and a patch's colour agree."""
    acc = np.zeros((len(vertices), 3))
    cnt = np.zeros(len(vertices))
    for li, (view, img) in enumerate(zip(views, blurred)):
        seen = np.zeros(len(vertices), bool)
        seen[faces[visible[:, li] > 0].ravel()] = True
        idx = np.flatnonzero(seen)
        if len(idx):
            acc[idx] += bilinear_rgb(img, project_vertices(vertices[idx], view)[0])
            cnt[idx] += 1
    out = np.full((len(vertices), 3), np.nan)
    out[cnt > 0] = acc[cnt > 0] / cnt[cnt > 0, None]
    return out


def _lines(fmt: str, rows: np.ndarray) -> str:
    """Text of one formatted line per row (faster than numpy.savetxt for large arrays)."""
    return (fmt * len(rows)) % tuple(rows.ravel().tolist()) if len(rows) else ""


def write_obj(path: Path, mtl_name: str, mesh: TexturedMesh, materials: list[str]) -> None:
    """OBJ with v, vt, vn and faces grouped by page (`usemtl` per page), 1-based v/vt/vn indices."""
    uv = mesh.atlas.page_uv()
    face_page = mesh.atlas.face_page
    order = np.argsort(face_page, kind="stable")
    f, vt = mesh.faces[order] + 1, mesh.atlas.corner_vt[order] + 1
    rows = np.stack([f[:, 0], vt[:, 0], f[:, 0], f[:, 1], vt[:, 1], f[:, 1], f[:, 2], vt[:, 2], f[:, 2]], 1)
    starts = np.searchsorted(face_page[order], np.arange(len(materials) + 1))
    with open(path, "w") as fh:
        fh.write(f"# occlusar textured scene mesh\nmtllib {mtl_name}\n")
        fh.write(_lines("v %.6f %.6f %.6f\n", mesh.vertices))
        fh.write(_lines("vt %.7f %.7f\n", uv))
        fh.write(_lines("vn %.4f %.4f %.4f\n", mesh.normals))
        for k, name in enumerate(materials):
            fh.write(f"usemtl {name}\n")
            fh.write(_lines("f %d/%d/%d %d/%d/%d %d/%d/%d\n", rows[starts[k] : starts[k + 1]]))


def write_textured(obj: Path, mesh: TexturedMesh, image_format: str) -> tuple[Path, list[Path]]:
    """Pages, MTL, then OBJ, each written under a temporary name and renamed; page images of an earlier,
    larger result are removed after. Returns (mtl path, page paths)."""
    mtl = obj.with_suffix(".mtl")
    pages = [obj.with_name(f"{obj.stem}_{k}.{image_format}") for k in range(len(mesh.pages))]
    params = [cv2.IMWRITE_JPEG_QUALITY, 92] if image_format == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    for path, img in zip(pages, mesh.pages):
        with atomic_path(path) as tmp:
            if not cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), params):
                raise write_failed(path)
    materials = [f"page{k}" for k in range(len(pages))]
    with atomic_path(mtl) as tmp:
        tmp.write_text(
            "".join(
                f"newmtl {m}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {p.name}\n\n"
                for m, p in zip(materials, pages)
            )
        )
    with atomic_path(obj) as tmp:
        write_obj(tmp, mtl.name, mesh, materials)
    for old in obj.parent.glob(f"{obj.stem}_*.*"):
        if old not in pages and old.suffix in (".jpg", ".png") and old.stem[len(obj.stem) + 1 :].isdigit():
            old.unlink(missing_ok=True)
    return mtl, pages


def texture_size(max_image_size: int, page_size: int) -> int:
    """Longer side (px) of the views the stage textures from."""
    return page_size if max_image_size <= 0 else min(max_image_size, page_size)


def load_views(ws: Workspace, max_image_size: int, page_size: int, skip: tuple[str, ...] = ()):
    """The undistorted views (DenseView, at most min(max_image_size, page_size) px) and their RGB images."""
    views = texture_dense_views(ws, texture_size(max_image_size, page_size), skip)
    return views, load_images(ws, views)


def texture_dense_views(ws: Workspace, size: int, skip: tuple[str, ...] = ()) -> list:
    """The undistorted views (DenseView, longer side at most `size`), in name order."""
    return [v for n, v in sorted(undistorted_views(ws, size).items()) if n not in skip]


def load_images(ws: Workspace, views: list, threads: int = 1) -> list[np.ndarray]:
    """The views' undistorted photos, (h, w, 3) uint8 RGB at their size, decoded on `threads` threads."""
    with ThreadPoolExecutor(max(1, threads)) as pool:
        return list(pool.map(lambda v: load_image(ws, v, grey=False), views))


def local_threads(executor: Executor | None) -> int:
    """Threads for the work done in this process: the local executor's processes, else the cores."""
    return executor.num_workers if executor is not None and executor.cfg.kind == "local" else cpu_count()


def distribute(executor: Executor | None, faces: int, views: int) -> bool:
    """Whether the per-view tests go to `executor` as tasks (Dask, or a local pool, on a scene large enough)."""
    if executor is None:
        return False
    if executor.cfg.kind == "dask":
        return faces * views >= DISTRIBUTE_FROM
    return executor.num_workers > 1 and faces * views >= LOCAL_DISTRIBUTE_FROM


def run_texture(
    ws: Workspace, cfg: TextureConfig, force: bool = False, executor: Executor | None = None
) -> TextureResult:
    """Texture the scene mesh the mesh stage recorded from the undistorted photos.

    executor : a Dask executor gets the per-view tests (one task per view, see texture_views) when the scene
    has at least DISTRIBUTE_FROM faces x views; else, and with a local one or none, they run in this process
    on `local_threads` threads (see LOCAL_DISTRIBUTE_FROM). The result is the same.
    """
    import trimesh

    if cfg.image_format not in ("jpg", "png"):
        raise InputError(f"texture image format must be jpg or png, not {cfg.image_format!r}")
    with ws.run_stage(STAGE, cfg, upstream=UPSTREAM, force=force) as st:
        if st.skipped:
            out = st.record.outputs
            return TextureResult(
                ws.path(out["textured_mesh"]),
                ws.path(out["mtl"]),
                [ws.path(p) for p in out["textures"]],
                st.record.stats,
                True,
            )
        inputs = {key: rec.fingerprint for key, rec in st.upstream.items()}  # the views' keys carry them
        mesh_path = ws.output("mesh", "ply", "texturing")
        src = trimesh.load(mesh_path, process=False)
        if len(src.faces) == 0:
            raise StageFailed("the scene mesh is empty: nothing to texture")
        size = texture_size(cfg.max_image_size, cfg.page_size)
        views = texture_dense_views(ws, size)
        tests, computed, t0, threads = None, 0, time.perf_counter(), local_threads(executor)
        if distribute(executor, len(src.faces), len(views)):
            with ThreadPoolExecutor(1) as reader:  # the photos load here while the workers test the views
                images = reader.submit(load_images, ws, views, 1)
                key = texture_views.view_key(cfg, size, inputs)
                tests, computed = texture_views.view_tests_on(
                    executor, ws, mesh_path, len(src.faces), views, size, cfg, key
                )
                images = images.result()
            log.info(
                "texture: %d of %d views tested on %s in %.1f s",
                computed,
                len(views),
                executor.description,
                time.perf_counter() - t0,
            )
        else:
            images = load_images(ws, views, threads)
        colours = getattr(src.visual, "vertex_colors", None)
        tex = texture_mesh(
            src.vertices,
            src.faces,
            views,
            images,
            cfg,
            None if colours is None else np.asarray(colours)[:, :3],
            tests,
            threads,
        )
        mtl, pages = write_textured(ws.scene_textured_obj, tex, cfg.image_format)
        texture_views.remove_view_files(ws)
        st.outputs = {"textured_mesh": ws.scene_textured_obj, "mtl": mtl, "textures": pages}
        st.stats = dict(
            tex.stats,
            views=len(views),
            texture_size=[views[0].width, views[0].height],
            views_tested_by_executor=computed,
        )
    return TextureResult(ws.scene_textured_obj, mtl, pages, st.record.stats, False)


def warm_kernels() -> float:
    """Compile the stage's numba rasterisers, or load them from numba's on-disk cache, by texturing a tiny
    scene (a 4 x 4 floor grid seen by two 64 x 48 views): the same calls as the stage makes, so the same
    argument types. Uncached, the compile costs about 12 CPU-s (a first `reconstruct`, a fresh checkout:
    `make setup` runs this once); cached, about 0.9 CPU-s of loading. reconstruct runs it on a thread beside
    COLMAP's mapper, which leaves a core idle. Returns the seconds it took."""
    from ..dense.views import DenseView
    from ..geometry import cam_from_world_looking_at

    t0 = time.perf_counter()
    w, h, f = 64, 48, 50.0
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    u = np.linspace(-1.0, 1.0, 5)
    x, y = np.meshgrid(u, u)
    vertices = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    i = np.arange(16).reshape(4, 4)
    i = (i // 4) * 5 + i % 4
    faces = np.concatenate(
        [np.stack([i, i + 1, i + 6], -1).reshape(-1, 3), np.stack([i, i + 6, i + 5], -1).reshape(-1, 3)]
    )
    views = [
        DenseView(f"warm{k}.jpg", K, cam_from_world_looking_at(c, (0, 0, 0)), w, h, 1.0)
        for k, c in enumerate([(-1.0, -2.0, 2.5), (1.0, -2.0, 2.5)])
    ]
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (h, w, 3), dtype=np.uint8) for _ in views]
    texture_mesh(vertices, faces, views, images, TextureConfig(page_size=128))
    return time.perf_counter() - t0


if __name__ == "__main__":  # `python -m occlusar.mesh.texture`: fill numba's cache (make setup)
    print(f"texture kernels ready in {warm_kernels():.1f} s")
