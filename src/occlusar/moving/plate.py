"""The background plate: the reconstructed scene with its appearance, rendered at a frame's pose.

What the camera would see if nothing had moved: the textured reconstruction (`mesh/scene_textured.obj`),
or a vertex-coloured mesh where there is no texture, drawn unlit (its colours are the photos' average) with
the video's camera, only inside given image rectangles. The mesh is split into spatial chunks so a small
rectangle draws only the chunks that can reach it.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError
from ..geometry import project
from ..workspace import fingerprint_files

log = logging.getLogger(__name__)

Rect = tuple[int, int, int, int]  # x0, y0, x1, y1 (pixels, x1/y1 exclusive)


def _obj_textures(path: Path) -> list[tuple[Path, Path]]:
    """(material file, texture file) pairs an OBJ names: its mtllib files and their map_Kd images."""
    head = path.open("rb").read(1 << 16).decode("utf-8", "replace")
    out = []
    for lib in re.findall(r"^mtllib\s+(.+?)\s*$", head, flags=re.M):
        mtl = path.parent / lib
        if not mtl.is_file():
            out.append((path, mtl))
            continue
        for tex in re.findall(r"^\s*map_Kd\s+(?:-\S+\s+\S+\s+)*(.+?)\s*$", mtl.read_text(errors="replace"), flags=re.M):
            out.append((mtl, mtl.parent / tex))
    return out


def check_appearance_files(path: Path) -> None:
    """InputError naming the first material or texture file an OBJ names that does not exist."""
    if path.suffix.lower() != ".obj":
        return
    for named_by, f in _obj_textures(path):
        if not f.is_file():
            raise InputError(
                f"texture {f} named by {named_by} is missing: the background plate of moving "
                "occluders needs the scene's appearance (restore it, or --moving off)"
            )


def has_appearance(mesh) -> bool:
    """Whether a trimesh mesh carries colours to draw: a texture image, or vertex/face colours that vary."""
    vis = getattr(mesh, "visual", None)
    if vis is None:
        return False
    if vis.kind == "texture":
        mat = getattr(vis, "material", None)
        img = getattr(mat, "image", None) or getattr(mat, "baseColorTexture", None)
        return img is not None and getattr(vis, "uv", None) is not None
    if vis.kind in ("vertex", "face"):
        c = np.asarray(vis.vertex_colors if vis.kind == "vertex" else vis.face_colors)[:, :3]
        return len(c) > 0 and bool(np.ptp(c, axis=0).max() > 0)
    return False


def load_appearance_mesh(path: Path):
    """The scene mesh at `path` with its appearance (trimesh.Trimesh); InputError when a texture it names is
    missing or it has neither texture nor vertex colours."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError(f"scene mesh {path} does not exist")
    check_appearance_files(path)
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:
        raise InputError(f"cannot load scene mesh {path}: {e.__class__.__name__}: {e}") from e
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(f"scene mesh {path} has no triangles")
    if not has_appearance(mesh):
        raise InputError(
            f"scene mesh {path} has no appearance (no texture, no vertex colours): moving occluders "
            "compare the video with it; give a textured or coloured mesh, or --moving off"
        )
    return mesh


def _sub(mesh, faces_idx: np.ndarray):
    """The trimesh of faces `faces_idx` of `mesh`, its vertices, UVs or vertex colours and material kept."""
    import trimesh

    f = np.asarray(mesh.faces)[faces_idx]
    used, inv = np.unique(f, return_inverse=True)
    vis = mesh.visual
    out = trimesh.Trimesh(np.asarray(mesh.vertices)[used], inv.reshape(-1, 3), process=False)
    if vis.kind == "texture":
        out.visual = trimesh.visual.TextureVisuals(uv=np.asarray(vis.uv)[used], material=vis.material)
    elif vis.kind == "vertex":
        out.visual = trimesh.visual.ColorVisuals(out, vertex_colors=np.asarray(vis.vertex_colors)[used])
    elif vis.kind == "face":
        out.visual = trimesh.visual.ColorVisuals(out, face_colors=np.asarray(vis.face_colors)[faces_idx])
    return out


def cached_appearance_mesh(path: Path, cache_dir: Path | None):
    """`load_appearance_mesh(path)`, kept in `cache_dir` as arrays (+ its texture as one PNG) for the next run:
    parsing a reconstruction's OBJ costs seconds, the arrays a fraction of one. The cache's name carries
    the fingerprint of the mesh and of the files it names, so an edited mesh or texture is read again."""
    import trimesh
    from PIL import Image

    path = Path(path)
    if cache_dir is None:
        return load_appearance_mesh(path)
    check_appearance_files(path)
    named = [f for _, f in _obj_textures(path)] if path.suffix.lower() == ".obj" else []
    key = fingerprint_files([path, *named])[:16]
    arrays, image = Path(cache_dir) / f"plate_{key}.npz", Path(cache_dir) / f"plate_{key}.png"
    if arrays.is_file():
        try:
            with np.load(arrays) as z:
                mesh = trimesh.Trimesh(z["vertices"], z["faces"], process=False)
                if "uv" in z:
                    mat = trimesh.visual.material.SimpleMaterial(image=Image.open(image).convert("RGB"))
                    mesh.visual = trimesh.visual.TextureVisuals(uv=z["uv"], material=mat)
                else:
                    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=z["colors"])
            return mesh
        except (OSError, KeyError, ValueError) as e:  # a damaged cache is rebuilt
            log.warning("ignoring the cached plate mesh %s: %s", arrays, e)
    mesh = load_appearance_mesh(path)
    Path(cache_dir).mkdir(parents=True, exist_ok=True)
    for old in Path(cache_dir).glob("plate_*"):  # caches of earlier meshes
        old.unlink(missing_ok=True)
    data = {"vertices": np.asarray(mesh.vertices), "faces": np.asarray(mesh.faces)}
    if mesh.visual.kind == "texture":
        data["uv"] = np.asarray(mesh.visual.uv)
        img = getattr(mesh.visual.material, "image", None) or mesh.visual.material.baseColorTexture
        with atomic_path(image) as tmp:
            img.convert("RGB").save(tmp, format="PNG", compress_level=1)
    else:
        data["colors"] = np.asarray(mesh.visual.vertex_colors)
    with atomic_path(arrays) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **data)
    return mesh


def split_textured(mesh, max_faces: int = 8_000) -> list[tuple[object, np.ndarray]]:
    """Spatial chunks of a textured or coloured trimesh, visuals kept: faces split at the median centroid
    along the longest side until a chunk holds at most `max_faces` (chunks of equal size wherever the
    mesh is dense, so a small rectangle draws few faces).

    Returns (chunk, its bounding-box corners (8, 3) world) pairs; the chunks' faces partition the mesh's.
    """
    cent = np.asarray(mesh.vertices)[np.asarray(mesh.faces)].mean(axis=1)
    groups, todo = [], [np.arange(len(cent))]
    while todo:
        idx = todo.pop()
        if len(idx) <= max_faces:
            groups.append(np.sort(idx))
            continue
        c = cent[idx]
        axis = int(np.argmax(c.max(0) - c.min(0)))
        order = idx[np.argsort(c[:, axis], kind="stable")]
        todo += [order[: len(order) // 2], order[len(order) // 2 :]]
    out = []
    for idx in groups:
        chunk = _sub(mesh, idx)
        a, b = chunk.bounds
        corners = np.array([[x, y, z] for x in (a[0], b[0]) for y in (a[1], b[1]) for z in (a[2], b[2])])
        out.append((chunk, corners))
    return out


class PlateRenderer:
    """Draws the background plate (unlit colours and depth) of one scene mesh inside image rectangles.

    renderer: an `occlusar` offscreen Renderer (shared with the compositor: one GL context); mesh: trimesh
    with appearance, world frame; K (3, 3) COLMAP convention and (width, height) of the pinhole image the
    rectangles refer to.
    """

    def __init__(
        self,
        renderer,
        mesh,
        K: np.ndarray,
        width: int,
        height: int,
        znear: float,
        zfar: float,
        chunk_faces: int = 8_000,
    ):
        self.renderer = renderer
        self.K = np.asarray(K, float)
        self.width, self.height = int(width), int(height)
        self.znear, self.zfar = znear, zfar
        self.chunks: list[tuple[str, np.ndarray]] = []
        material = None  # one material (one texture upload) shared by every chunk
        for k, (chunk, box) in enumerate(split_textured(mesh, chunk_faces)):
            name = f"plate:{k}"
            # indexed vertices (less vertex work) unless colours are per face, which needs them unshared
            renderer.add_mesh(name, chunk, smooth=chunk.visual.kind != "face", material=material)
            if chunk.visual.kind == "texture":  # pyrender drops vertex colours when given a material
                material = material or renderer.material_of(name)
            self.chunks.append((name, box))

    def _chunks_in(self, rect: Rect, cam_from_world: np.ndarray) -> list[str]:
        x0, y0, x1, y1 = rect
        out = []
        for name, corners in self.chunks:
            uv, z = project(self.K, cam_from_world, corners)
            if np.all(z <= self.znear):
                continue
            if np.any(z <= self.znear):
                out.append(name)
                continue
            lo, hi = uv.min(0), uv.max(0)
            if lo[0] < x1 and hi[0] > x0 and lo[1] < y1 and hi[1] > y0:
                out.append(name)
        return out

    def render(
        self, cam_from_world: np.ndarray, rect: Rect, K: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Plate colour (h, w, 3) uint8 and depth (h, w) float32 (0 = no scene) inside `rect`.

        K: the camera the rectangle refers to (default: the renderer's own; a scaled copy draws the plate at
        another resolution, `rect` then in its pixels).
        """
        x0, y0, x1, y1 = rect
        K = (self.K if K is None else np.asarray(K, float)).copy()
        scale = K[0, 0] / self.K[0, 0]
        K[0, 2] -= x0
        K[1, 2] -= y0
        only = self._chunks_in(tuple(int(round(v / scale)) for v in rect), cam_from_world)
        if not only:
            return np.zeros((y1 - y0, x1 - x0, 3), np.uint8), np.zeros((y1 - y0, x1 - x0), np.float32)
        return self.renderer.render(
            K, cam_from_world, x1 - x0, y1 - y0, only=only, flat=True, znear=self.znear, zfar=self.zfar
        )

    def close(self) -> None:
        for name, _ in self.chunks:
            self.renderer.remove_mesh(name)
        self.chunks = []
