"""The background plate: the reconstructed scene with its appearance, rendered at a frame's pose.

What the camera would see if nothing had moved: the textured reconstruction (`mesh/scene_textured.obj`),
or a vertex-coloured mesh where there is no texture, drawn unlit (its colours are the photos' average) with
the video's camera, only inside given image rectangles, drawing only the faces that can reach them
(`PlateRenderer`).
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


def vertex_colours(mesh) -> np.ndarray:
    """(V, 3) uint8 colour per vertex of a textured or coloured trimesh: the texture (blurred slightly: a
    plate vertex stands for a few texels) sampled at each vertex's UV, or the vertex / face colours."""
    vis = mesh.visual
    if vis.kind == "texture":
        img = _texture_array(getattr(vis.material, "image", None) or vis.material.baseColorTexture)
        return _sample(img, np.asarray(vis.uv, np.float64))
    if vis.kind == "face":
        faces = np.asarray(mesh.faces)
        fc = np.repeat(np.asarray(vis.face_colors)[:, :3].astype(np.float64), 3, axis=0)
        return _average_into(faces.reshape(-1), fc, len(mesh.vertices))[0]
    return np.asarray(vis.vertex_colors)[:, :3].astype(np.uint8)


def _texture_array(image) -> np.ndarray:
    import cv2

    return cv2.GaussianBlur(np.asarray(image.convert("RGB")), (0, 0), 1.0)


def _sample(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 texels of `img` (h, w, 3) at OBJ texture coordinates `uv` (N, 2) (v up), nearest."""
    h, w = img.shape[:2]
    uv = np.nan_to_num(uv)
    x = np.clip(np.rint(uv[:, 0] * w - 0.5).astype(int), 0, w - 1)
    y = np.clip(np.rint((1.0 - uv[:, 1]) * h - 0.5).astype(int), 0, h - 1)
    return img[y, x]


def _average_into(index: np.ndarray, colours: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per target k < n: the mean (n, 3) uint8 of the `colours` (M, 3) whose `index` (M,) is k, and (n,) bool
    whether there was any."""
    count = np.bincount(index, minlength=n)
    acc = np.stack([np.bincount(index, colours[:, c], minlength=n) for c in range(3)], 1)
    return np.rint(acc / np.maximum(count, 1)[:, None]).astype(np.uint8), count > 0


def _mtl_textures(obj: Path, lines: list[bytes]) -> dict[str, Path]:
    """Material name -> its map_Kd image, from the mtllib files an OBJ's lines name."""
    out = {}
    for ln in lines:
        if ln[:7] != b"mtllib ":
            continue
        mtl = obj.parent / ln[7:].decode(errors="replace").strip()
        name = None
        for m in mtl.read_text(errors="replace").splitlines():
            m = m.strip()
            if m.startswith("newmtl "):
                name = m[7:].strip()
            elif m.startswith("map_Kd ") and name is not None:
                out[name] = mtl.parent / m.split()[-1]
    return out


def _obj_vertex_colours(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices (V, 3), colours (V, 3) uint8) of a textured triangle OBJ, each vertex the mean of its
    corners' texels, read with numpy (trimesh takes seconds for a reconstruction's OBJ); None for an OBJ this
    reader does not cover (polygons, negative indices, no texture coordinates): load it in full then."""
    from PIL import Image

    lines = path.read_bytes().splitlines()
    v = [ln[2:] for ln in lines if ln[:2] == b"v "]
    vt = [ln[3:] for ln in lines if ln[:3] == b"vt "]
    if not v or not vt:
        return None
    try:
        verts = np.array(b" ".join(v).split(), np.float64).reshape(len(v), -1)[:, :3]
        uvs = np.array(b" ".join(vt).split(), np.float64).reshape(len(vt), -1)[:, :2]
    except ValueError:
        return None
    textures = _mtl_textures(path, [ln for ln in lines if ln[:7] == b"mtllib "])
    groups: dict[bytes, list[bytes]] = {}
    current = b""
    for ln in lines:
        if ln[:2] == b"f ":
            groups.setdefault(current, []).append(ln[2:])
        elif ln[:7] == b"usemtl ":
            current = ln[7:].strip()
    index, colours = [], []
    for mat, faces in groups.items():
        tex = textures.get(mat.decode(errors="replace"))
        if tex is None:
            continue
        first = faces[0].split()
        if len(first) != 3 or first[0].count(b"/") not in (1, 2) or b"//" in first[0]:
            return None
        per = first[0].count(b"/") + 1
        try:
            idx = np.array(b" ".join(faces).replace(b"/", b" ").split(), np.int64).reshape(len(faces), 3, per)
        except ValueError:
            return None
        if idx.min() < 1 or idx[..., 0].max() > len(verts) or idx[..., 1].max() > len(uvs):
            return None
        img = _texture_array(Image.open(tex))
        index.append(idx[..., 0].reshape(-1) - 1)
        colours.append(_sample(img, uvs[idx[..., 1].reshape(-1) - 1]).astype(np.float64))
    if not index:
        return None
    col, seen = _average_into(np.concatenate(index), np.concatenate(colours), len(verts))
    return verts[seen], col[seen]


def appearance_points(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The appearance of the scene mesh at `path` as coloured points: vertices (V, 3) world and colours (V, 3)
    uint8. InputError as `load_appearance_mesh` (no such mesh, a missing texture, no appearance)."""
    path = Path(path)
    if path.suffix.lower() == ".obj" and path.is_file():
        check_appearance_files(path)
        got = _obj_vertex_colours(path)
        if got is not None:
            return got
    mesh = load_appearance_mesh(path)
    return np.asarray(mesh.vertices, np.float64), vertex_colours(mesh)


def transfer_colours(src: np.ndarray, colours: np.ndarray, dst: np.ndarray, k: int = 4) -> np.ndarray:
    """(M, 3) uint8 colours at points `dst` (M, 3): the inverse-distance mean of the `colours` (N, 3) of their
    `k` nearest `src` (N, 3) points."""
    from scipy.spatial import cKDTree

    k = max(1, min(k, len(src)))
    d, i = cKDTree(src).query(dst, k=k)
    d, i = d.reshape(len(dst), k), i.reshape(len(dst), k)
    w = 1.0 / np.maximum(d, 1e-9)
    c = (colours[i].astype(np.float64) * w[..., None]).sum(1) / w.sum(1)[:, None]
    return np.rint(c).astype(np.uint8)


def face_count(path: Path) -> int:
    """Triangles (faces) of the mesh file at `path`, from its text or header (an OBJ's `f` lines, a PLY's
    face element); other formats are loaded."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".obj":
        data = path.read_bytes()
        return data.count(b"\nf ") + data.startswith(b"f ")
    if suffix == ".ply":
        with open(path, "rb") as fh:
            head = fh.read(4096).split(b"end_header")[0].decode("ascii", "replace")
        got = re.search(r"^element face (\d+)", head, flags=re.M)
        if got:
            return int(got.group(1))
    return len(load_appearance_mesh(path).faces)


PATCH_FACES = 256
"""Faces per patch of the culled plate (`face_patches`, `PlateRenderer`)."""


def plate_mesh(occluder, path: Path, cache_dir: Path | None, patch_faces: int = PATCH_FACES):
    """The background plate's mesh: the composite's occluder (trimesh, world frame, already decimated: the
    software rasteriser's cost per frame follows the triangles drawn) coloured from the appearance of the
    scene mesh at `path` (its texture, or its vertex colours) at the nearest points. Returns a
    vertex-coloured trimesh; InputError as `appearance_points`.

    A mesh with no more faces than the occluder (a small or given mesh) is the plate itself, textured.
    The colours are kept in `cache_dir` for the next run, under a name carrying the fingerprint of the mesh,
    of the files it names and of the occluder's geometry (an edited mesh or texture is read again), with
    the occluder's patches for culling (`face_patches` of `patch_faces`: the same for the same geometry),
    which the returned mesh carries in `metadata["face_patches"]` for `PlateRenderer`. A cache that is
    there also says the mesh is larger than the occluder (it is written only then): its faces are not
    counted again (a reconstruction's OBJ is tens of MB).
    """
    import hashlib

    import trimesh

    path = Path(path)
    check_appearance_files(path)
    v, f = np.asarray(occluder.vertices, np.float64), np.asarray(occluder.faces)
    cached = None
    if cache_dir is not None:
        named = [t for _, t in _obj_textures(path)] if path.suffix.lower() == ".obj" else []
        geometry = np.ascontiguousarray(v, np.float32).tobytes() + np.ascontiguousarray(f, np.int64).tobytes()
        key = fingerprint_files([path, *named])[:12] + hashlib.sha1(geometry).hexdigest()[:8]
        cached = Path(cache_dir) / f"plate_{key}.npz"
    colours = patches = None
    if cached is not None and cached.is_file():
        try:
            with np.load(cached) as z:
                colours = z["colors"] if len(z["colors"]) == len(v) else None
                if colours is not None and "patch" in z.files and int(z["patch_faces"]) == patch_faces:
                    patches = (z["patch"], z["patch_sizes"], z["patch_corners"])
                    patches = patches if len(patches[0]) == len(f) else None
        except (OSError, KeyError, ValueError) as e:  # a damaged cache is rebuilt
            log.warning("ignoring the cached plate colours %s: %s", cached, e)
            colours = None
    if colours is None and face_count(path) <= len(f):  # as small as the occluder: drawn as it is, textured
        return load_appearance_mesh(path)
    if colours is None or patches is None:
        if colours is None:
            colours = transfer_colours(*appearance_points(path), v)
        patches = face_patches(v, f, patch_faces)
        if cached is not None:
            cached.parent.mkdir(parents=True, exist_ok=True)
            for old in cached.parent.glob("plate_*"):  # caches of earlier meshes
                old.unlink(missing_ok=True)
            with atomic_path(cached) as tmp:
                with open(tmp, "wb") as fh:
                    np.savez(
                        fh,
                        colors=colours,
                        patch=patches[0],
                        patch_sizes=patches[1],
                        patch_corners=patches[2],
                        patch_faces=patch_faces,
                    )
    out = trimesh.Trimesh(v, f, process=False)
    out.visual = trimesh.visual.ColorVisuals(out, vertex_colors=np.c_[colours, np.full(len(v), 255, np.uint8)])
    out.metadata["face_patches"] = (patch_faces, *patches)
    return out


def _median_split(cent: np.ndarray, max_faces: int) -> list[np.ndarray]:
    """Face index groups of at most `max_faces`: the faces of centroids `cent` (F, 3) split at the median
    along the longest side of each group's extent, recursively (equal sizes wherever the mesh is dense)."""
    groups, todo = [], [np.arange(len(cent))]
    while todo:
        idx = todo.pop()
        if len(idx) <= max_faces:
            groups.append(idx)
            continue
        c = cent[idx]
        axis = int(np.argmax(c.max(0) - c.min(0)))
        order = idx[np.argsort(c[:, axis], kind="stable")]
        todo += [order[: len(order) // 2], order[len(order) // 2 :]]
    return groups


def _box_corners(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the box from `a` to `b` (3,), corner k taking b's coordinate i where bit 2-i of k is set."""
    return np.array([[x, y, z] for x in (a[0], b[0]) for y in (a[1], b[1]) for z in (a[2], b[2])])


def split_textured(mesh, max_faces: int = 8_000) -> list[tuple[object, np.ndarray]]:
    """Spatial chunks of a textured or coloured trimesh, visuals kept (`_median_split`, so a small
    rectangle draws few faces).

    Returns (chunk, its bounding-box corners (8, 3) world) pairs; the chunks' faces partition the mesh's.
    """
    cent = np.asarray(mesh.vertices)[np.asarray(mesh.faces)].mean(axis=1)
    out = []
    for idx in _median_split(cent, max_faces):
        chunk = _sub(mesh, np.sort(idx))
        out.append((chunk, _box_corners(*chunk.bounds)))
    return out


def face_patches(
    vertices: np.ndarray, faces: np.ndarray, max_faces: int = 256
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Small spatial patches of a mesh's faces, for culling (`_median_split`).

    vertices (V, 3), faces (F, 3). Returns (patch (F,) int32 the patch of each face, sizes (C,) faces per
    patch, corners (C, 8, 3) of each patch's bounding box).
    """
    groups = _median_split(vertices[faces].mean(axis=1), max_faces)
    patch = np.empty(len(faces), np.int32)
    corners = np.empty((len(groups), 8, 3))
    for k, idx in enumerate(groups):
        patch[idx] = k
        p = vertices[faces[idx].ravel()]
        corners[k] = _box_corners(p.min(0), p.max(0))
    return patch, np.array([len(g) for g in groups]), corners


_BOX_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
"""The 12 edges of a box whose corners are numbered as `face_patches` lists them (one coordinate differs)."""


def boxes_reaching(
    corners: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray, rects: list[Rect], znear: float
) -> np.ndarray:
    """(C,) bool: the boxes (C, 8, 3) of world corners (numbered as `face_patches` does) whose projection
    can reach one of the image rectangles `rects` (pinhole pixels of K): the bounding box of their
    projection overlaps a rectangle (a pixel of slack: multisamples). A box crossing the near plane is
    clipped by it first (its corners in front and the points where its edges cross the plane are
    projected), as the rasteriser clips what it holds. Conservative: what a box holds draws no pixel
    inside the rectangles when it is not kept."""
    cfw = np.asarray(cam_from_world, float)
    K = np.asarray(K, float)
    X = (corners.reshape(-1, 3) @ cfw[:3, :3].T + cfw[:3, 3]).reshape(-1, 8, 3)
    front = X[..., 2] > znear
    zs = np.where(front, X[..., 2], 1.0)
    p = X @ K.T
    u, v = p[..., 0] / zs, p[..., 1] / zs
    inf = np.inf
    lo_u, hi_u = np.where(front, u, inf).min(1), np.where(front, u, -inf).max(1)
    lo_v, hi_v = np.where(front, v, inf).min(1), np.where(front, v, -inf).max(1)
    cross = np.flatnonzero(front.any(1) & ~front.all(1))
    if len(cross):
        T = X[cross]
        for a, b in _BOX_EDGES:
            za, zb = T[:, a, 2] - znear, T[:, b, 2] - znear
            hit = za * zb < 0
            t = np.where(hit, za / np.where(hit, za - zb, 1.0), 0.0)
            q = (T[:, a] + t[:, None] * (T[:, b] - T[:, a])) @ K.T
            qu, qv = q[:, 0] / znear, q[:, 1] / znear
            lo_u[cross] = np.where(hit, np.minimum(lo_u[cross], qu), lo_u[cross])
            hi_u[cross] = np.where(hit, np.maximum(hi_u[cross], qu), hi_u[cross])
            lo_v[cross] = np.where(hit, np.minimum(lo_v[cross], qv), lo_v[cross])
            hi_v[cross] = np.where(hit, np.maximum(hi_v[cross], qv), hi_v[cross])
    keep = np.zeros(len(X), bool)
    for x0, y0, x1, y1 in rects:
        keep |= (lo_u < x1 + 1) & (hi_u > x0 - 1) & (lo_v < y1 + 1) & (hi_v > y0 - 1)
    return keep


def _inside(a: Rect, b: Rect) -> bool:
    return a[0] >= b[0] and a[1] >= b[1] and a[2] <= b[2] and a[3] <= b[3]


class PlateRenderer:
    """Draws the background plate (unlit colours and depth) of one scene mesh inside image rectangles.

    renderer: the compositor's renderer (`view.gl.ArrayRenderer` or `view.offscreen.Renderer`; the culled
    plate goes to an array renderer as arrays, so it is drawn in the frame's own GL context without pyrender:
    about a quarter less CPU a plate render); mesh: trimesh with appearance, world frame; K (3, 3) COLMAP convention and (width, height) of the pinhole image the
    rectangles refer to.

    A vertex-coloured mesh (the reconstruction's plate) is drawn as the faces that can reach the frame's
    rectangles only: the software rasteriser's cost follows the triangles submitted (a 60k-face plate
    costs about as much in an 8x8 viewport as in a 120x90 one), while the rectangles around the objects
    see a fraction of the scene. The faces are culled in small spatial patches (`patch_faces` each, by
    their boxes: testing every face costs more than drawing it) and drawn as one primitive (pyrender's
    cost per draw call exceeds a small patch's); the subset is chosen for the rectangles grown by `grow`
    and kept (not uploaded again) while the frame's rectangles need no patch outside it: along a video it
    changes every few frames. The pixels are those of the whole mesh drawn (no face left out can reach
    them).
    A textured mesh is drawn in spatial chunks (one texture, shared) culled by their boxes.
    """

    grow = 0.25
    """The subset is drawn for the rectangles grown by this share of their size (and 16 px) per side..."""
    shrink = 4.0
    """...and chosen again when it holds more than this many times the faces the frame needs."""

    def __init__(
        self,
        renderer,
        mesh,
        K: np.ndarray,
        width: int,
        height: int,
        znear: float,
        zfar: float,
        chunk_faces: int = 20_000,
        cull_faces: bool = True,
        patch_faces: int = PATCH_FACES,
        multisample: bool = True,
    ):
        self.renderer = renderer
        self.K = np.asarray(K, float)
        self.width, self.height = int(width), int(height)
        self.znear, self.zfar = znear, zfar
        self.chunks: list[tuple[str, np.ndarray]] = []
        self.culled = cull_faces and getattr(mesh.visual, "kind", None) == "vertex"
        # the culled plate's renders (a renderer of arrays) without multisampling: `multisample`=False
        self._render_kw = {} if multisample else {"multisample": False}
        self.rebuilds = 0
        if self.culled:
            self._vertices = np.asarray(mesh.vertices, np.float64)
            self._faces = np.asarray(mesh.faces, np.int64)
            self._colours = np.asarray(mesh.visual.vertex_colors, np.uint8)
            self._colours_f: np.ndarray | None = None  # as float32 in [0, 1], for a renderer of arrays
            known = getattr(mesh, "metadata", {}).get("face_patches")  # `plate_mesh`'s, from its cache
            if known is not None and known[0] == patch_faces and len(known[1]) == len(self._faces):
                self._patch, self._patch_faces, self._boxes = known[1:]
            else:
                self._patch, self._patch_faces, self._boxes = face_patches(self._vertices, self._faces, patch_faces)
            self._drawn = np.zeros(len(self._boxes), bool)  # the patches of the subset on the GPU
            self._present = False
            self._pose: np.ndarray | None = None  # the pose, patches and rectangles `prepare` last checked
            self._needed = self._drawn
            self._rects: list[Rect] = []
            return
        material = None  # one material (one texture upload) shared by every chunk
        for k, (chunk, box) in enumerate(split_textured(mesh, chunk_faces)):
            name = f"plate:{k}"
            # indexed vertices (less vertex work) unless colours are per face, which needs them unshared
            renderer.add_mesh(name, chunk, smooth=chunk.visual.kind != "face", material=material)
            if chunk.visual.kind == "texture":  # pyrender drops vertex colours when given a material
                material = material or renderer.material_of(name)
            self.chunks.append((name, box))

    _name = "plate:faces"

    def _grown(self, rects: list[Rect]) -> list[Rect]:
        out = []
        for x0, y0, x1, y1 in rects:
            g = max(16.0, self.grow * max(x1 - x0, y1 - y0))
            out.append((max(x0 - g, 0.0), max(y0 - g, 0.0), min(x1 + g, self.width), min(y1 + g, self.height)))
        return out

    def prepare(self, cam_from_world: np.ndarray, rects: list[Rect]) -> None:
        """Make sure the drawn subset holds every patch that can reach `rects` (pinhole pixels of K) at this
        pose: uploads a new subset (the patches reaching the rectangles grown) only when one is missing, or
        when the subset holds far more faces than needed. Nothing for a chunked (textured) plate."""
        if not self.culled:
            return
        cam_from_world = np.asarray(cam_from_world, float)
        needed = boxes_reaching(self._boxes, self.K, cam_from_world, rects, self.znear)
        if self._pose is not None and np.array_equal(self._pose, cam_from_world):
            needed |= self._needed  # another rectangle of the same frame
            rects = self._rects + list(rects)
        self._pose, self._needed, self._rects = cam_from_world, needed, list(rects)
        n_needed, n_drawn = self._patch_faces[needed].sum(), self._patch_faces[self._drawn].sum()
        if self._present and not np.any(needed & ~self._drawn) and n_drawn <= self.shrink * n_needed:
            return
        keep = needed | boxes_reaching(self._boxes, self.K, cam_from_world, self._grown(rects), self.znear)
        if self._present:
            self.renderer.remove_mesh(self._name)
            self._present = False
        self._drawn = keep
        if not keep.any():
            return
        f = self._faces[keep[self._patch]]
        used = np.zeros(len(self._vertices), bool)
        used[f.ravel()] = True
        index = np.cumsum(used) - 1
        if hasattr(self.renderer, "add_primitives"):  # a renderer of arrays: the frame's renders' own context
            self.renderer.add_primitives(self._name, [self._primitive(used, index[f])])
        else:
            import trimesh

            sub = trimesh.Trimesh(self._vertices[used], index[f], process=False)
            sub.visual = trimesh.visual.ColorVisuals(sub, vertex_colors=self._colours[used])
            self.renderer.add_mesh(self._name, sub, smooth=True)
        self._present = True
        self.rebuilds += 1

    def _primitive(self, used: np.ndarray, faces: np.ndarray):
        """The subset's `view.gl.Primitive`: vertices `used` (V,) bool, `faces` (F, 3) indexing the used ones.
        What pyrender draws for the vertex-coloured trimesh of them (`add_mesh(smooth=True)`), so the same
        pixels: float32 positions, colours / 255 as float32, alpha blending, back faces culled; no normals
        (an unlit render does not read them)."""
        from ..view.gl import Primitive

        if self._colours_f is None:
            self._colours_f = (self._colours / 255.0).astype(np.float32)
        return Primitive(
            positions=self._vertices[used].astype(np.float32),
            colors=self._colours_f[used],
            indices=faces.astype(np.uint32),
            blend=True,
            double_sided=False,
        )

    @property
    def faces_drawn(self) -> int:
        """Faces of the subset on the GPU (a culled plate), else of the whole mesh's chunks."""
        if self.culled:
            return int(self._patch_faces[self._drawn].sum()) if self._present else 0
        return -1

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

    def _full(self, rect: Rect, K: np.ndarray) -> tuple:
        """`rect` (pixels of camera K, a scaled copy of self.K) in pixels of self.K."""
        scale = K[0, 0] / self.K[0, 0]
        return tuple(v / scale for v in rect)

    def _only(self, cam_from_world: np.ndarray, full: tuple) -> list[str]:
        """The meshes to draw for rectangle `full` (pixels of self.K) at this pose; a culled plate's subset
        made to hold every patch that can reach it first (`prepare`)."""
        if self.culled:
            done = self._pose is not None and np.array_equal(self._pose, cam_from_world)
            if not (done and any(_inside(full, r) for r in self._rects)):
                self.prepare(cam_from_world, [full])
            return [self._name] if self._present else []
        return self._chunks_in(tuple(int(round(v)) for v in full), cam_from_world)

    def _draw(self, cam_from_world: np.ndarray, rect: Rect, K: np.ndarray, only: list[str]):
        x0, y0, x1, y1 = rect
        if not only:
            return np.zeros((y1 - y0, x1 - x0, 3), np.uint8), np.zeros((y1 - y0, x1 - x0), np.float32)
        K = K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        kw = self._render_kw if self.culled and hasattr(self.renderer, "add_primitives") else {}
        return self.renderer.render(
            K, cam_from_world, x1 - x0, y1 - y0, only=only, flat=True, znear=self.znear, zfar=self.zfar, **kw
        )

    def render(
        self, cam_from_world: np.ndarray, rect: Rect, K: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Plate colour (h, w, 3) uint8 and depth (h, w) float32 (0 = no scene) inside `rect`.

        K: the camera the rectangle refers to (default: the renderer's own; a scaled copy draws the plate at
        another resolution, `rect` then in its pixels).
        """
        K = self.K if K is None else np.asarray(K, float)
        return self._draw(cam_from_world, rect, K, self._only(cam_from_world, self._full(rect, K)))

    def close(self) -> None:
        for name, _ in self.chunks:
            self.renderer.remove_mesh(name)
        self.chunks = []
        if self.culled and self._present:
            self.renderer.remove_mesh(self._name)
            self._present = False
