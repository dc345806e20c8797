"""Virtual objects: OBJ (+ MTL materials and textures) loading and placement in reconstruction coordinates.

With no placement an OBJ's own coordinates are taken as reconstruction (world) coordinates, so an object
exported from a tool that loaded `mesh/scene.obj` lands where it was placed. A `Placement` composes on
top: `world_from_object = T(position) @ R(rotation) @ S(scale)`, i.e. scale and rotation act about the
OBJ's origin, then the translation moves it.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry import se3
from .obj_arrays import read_plain_obj
from .ply_arrays import used_vertices

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Placement:
    """Where to put an OBJ: position (3,) world units, rotation (3,) degrees (extrinsic x, y, z), scale."""

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 1.0
    matrix: tuple | None = None  # optional explicit world_from_object (4x4 nested tuple), applied last

    def world_from_object(self) -> np.ndarray:
        """(4, 4) float64 transform from OBJ coordinates to reconstruction (world) coordinates."""
        if any(self.rotation_deg):
            from scipy.spatial.transform import Rotation  # scipy.spatial costs a composite's start ~0.5 CPU s

            R = Rotation.from_euler("xyz", self.rotation_deg, degrees=True).as_matrix()
        else:  # what scipy gives for no rotation, exactly, without its import
            R = np.eye(3)
        T = se3(R * self.scale, self.position)
        if self.matrix is not None:
            T = np.asarray(self.matrix, dtype=np.float64) @ T
        return T


HULL_POINTS = 5000
"""Above this many vertices an object's hull is computed (scipy's Qhull); below, its vertices stand for it."""


class VirtualObject:
    """One loaded OBJ: its trimesh.Scene (object coordinates) and world_from_object (4, 4).

    An OBJ of the common case (`obj_arrays.read_plain_obj`) is read into arrays (`primitives`, `vertices`)
    and its trimesh.Scene is loaded only when asked for (`scene`): the compositor draws the arrays, so its
    first frame does not wait for trimesh's import.
    """

    def __init__(
        self,
        name: str,
        path: Path | None,
        scene=None,
        world_from_object: np.ndarray | None = None,
        primitives: list | None = None,
        vertices: np.ndarray | None = None,
    ):
        self.name, self.path = name, path
        self._scene = scene
        self.world_from_object = np.eye(4) if world_from_object is None else world_from_object
        self.primitives = primitives
        """`view.gl.Primitive`s of the object (object frame), or None: drawn from `scene`."""
        self.vertices = vertices
        """(V, 3) float64, the vertices its faces use (object frame), with `primitives`."""

    @property
    def scene(self):
        """The trimesh.Scene of the OBJ (object coordinates), loaded on first use for an array object."""
        if self._scene is None:
            import trimesh

            self._scene = trimesh.load(str(self.path), force="scene", process=False)
        return self._scene

    def _bounds(self) -> np.ndarray:
        if self.vertices is not None:
            return np.array([self.vertices.min(0), self.vertices.max(0)])
        return np.asarray(self.scene.bounds, dtype=np.float64)

    def corners_world(self) -> np.ndarray:
        """The 8 corners (8, 3) of the object's bounding box, world frame."""
        lo, hi = self._bounds()
        c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        return c @ self.world_from_object[:3, :3].T + self.world_from_object[:3, 3]

    def hull_world(self) -> np.ndarray:
        """Points (M, 3) whose convex hull is the object's, world frame: a tight bound of its image (the
        hull's vertices; an array object's own vertices when it has at most HULL_POINTS: the same hull,
        the same extremes along every direction, so the same image rectangle, without scipy's import)."""
        if self.vertices is not None and len(self.vertices) <= HULL_POINTS:
            pts = self.vertices
        else:
            pts = self._hull_points()
        return pts @ self.world_from_object[:3, :3].T + self.world_from_object[:3, 3]

    def _hull_points(self) -> np.ndarray:
        from scipy.spatial import ConvexHull, QhullError

        if self.vertices is not None:
            pts = self.vertices
        else:
            import trimesh

            meshes = [g for g in self.scene.dump() if isinstance(g, trimesh.Trimesh)]
            pts = np.concatenate([np.asarray(m.vertices, dtype=np.float64) for m in meshes])
        try:
            return pts[ConvexHull(pts).vertices]
        except (QhullError, ValueError):  # flat or degenerate: keep the box corners
            lo, hi = pts.min(0), pts.max(0)
            return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def load_virtual(path: str | Path, placement: Placement | None = None, name: str | None = None) -> VirtualObject:
    """Load an OBJ with its MTL materials and textures; InputError naming the file if it is unusable.

    A material library or texture that the OBJ names but that is missing is drawn grey (trimesh's
    fallback) with one warning naming each missing file.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"virtual object {path} does not exist")
    T = (placement or Placement()).world_from_object()
    plain = read_plain_obj(path)
    if plain is not None:  # the common case, read without trimesh (its checks hold by construction)
        v, f, prim = plain
        used = used_vertices(v, f)
        return VirtualObject(name or path.stem, path, None, T, primitives=[prim], vertices=used)
    import trimesh

    try:
        scene = trimesh.load(str(path), force="scene", process=False)
    except IndexError as e:  # a face refers to a vertex the file does not have
        raise InputError(
            _bad_face_line(path) or f"cannot load virtual object {path}: a face index is out of range"
        ) from e
    except Exception as e:  # trimesh raises many types on garbage
        raise InputError(f"cannot load virtual object {path}: {_one_line(e)}") from e
    geoms = [g for g in scene.geometry.values() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    if not geoms:
        raise InputError(f"virtual object {path} has no triangles (not a usable OBJ)")
    if any(np.asarray(g.vertices).ndim != 2 or np.asarray(g.vertices).shape[1] != 3 for g in geoms):
        raise InputError(f"virtual object {path}: a vertex line does not have 3 coordinates (v x y z)")
    bounds = np.asarray(scene.bounds, dtype=np.float64)
    if not np.all(np.isfinite(bounds)):
        raise InputError(f"virtual object {path} has non-finite vertex coordinates")
    for kind, missing in missing_material_files(path):
        log.warning(
            "virtual object %s: %s %s not found, drawn %s",
            path.name,
            kind,
            missing,
            "grey" if kind == "material library" else "in the material's plain colour",
        )
    return VirtualObject(name or path.stem, path, scene, T)


def _one_line(e: Exception) -> str:
    return f"{type(e).__name__}: {' '.join(str(e).split())}"


def _obj_lines(path: Path):
    """(line number, keyword, rest) of every statement of an OBJ or MTL file (undecodable bytes replaced)."""
    with open(path, encoding="utf-8", errors="replace") as f:
        for ln, line in enumerate(f, 1):
            parts = line.strip().split(None, 1)
            if parts and not parts[0].startswith("#"):
                yield ln, parts[0], parts[1] if len(parts) > 1 else ""


def _bad_face_line(path: Path) -> str | None:
    """The message for the first face whose v/vt/vn index is out of range, None if there is none."""
    kinds = ("v", "vt", "vn")
    total = dict.fromkeys(kinds, 0)
    for _, kw, _ in _obj_lines(path):
        if kw in total:
            total[kw] += 1
    seen = dict.fromkeys(kinds, 0)
    for ln, kw, rest in _obj_lines(path):
        if kw in seen:
            seen[kw] += 1
        if kw != "f":
            continue
        for corner in rest.split():
            for kind, text in zip(kinds, corner.split("/")):
                if not text:
                    continue
                try:
                    i = int(text)
                except ValueError:
                    return f"virtual object {path}, line {ln}: face index {text!r} is not an integer"
                # positive indices count from the file's first vertex, negative ones back from this line
                have, where = (total[kind], "in the file") if i > 0 else (seen[kind], "before it")
                if not (1 <= i <= have if i > 0 else -have <= i <= -1):
                    return (
                        f"virtual object {path}, line {ln}: face 'f {rest.strip()}' refers to {kind} {i}, "
                        f"but there are {have} {kind} lines {where}"
                    )
    return None


def missing_material_files(path: str | Path) -> list[tuple[str, str]]:
    """Material libraries (`mtllib`) and texture maps (`map_*`) an OBJ names that do not exist.

    Relative names resolve against the OBJ's folder (libraries) and the MTL's folder (maps).
    Returns ("material library" | "texture", name as written), once each, in the order found.
    """
    path = Path(path)
    missing: list[tuple[str, str]] = []
    for _, kw, rest in _obj_lines(path):
        if kw != "mtllib" or not rest.strip():
            continue
        name = rest.strip()
        mtl = path.parent / name
        if not mtl.is_file():
            split = [path.parent / n for n in name.split()]  # several libraries on one line
            if len(split) > 1 and all(p.is_file() for p in split):
                libs = split
            else:
                missing.append(("material library", name))
                continue
        else:
            libs = [mtl]
        for lib in libs:
            for _, mkw, mrest in _obj_lines(lib):
                if mkw.lower().startswith("map_") or mkw.lower() in ("bump", "disp", "decal", "refl", "norm"):
                    tex = mrest.split()[-1] if mrest.split() else ""  # options (-s 1 1 1 ...) come first
                    if tex and not (lib.parent / tex).is_file() and ("texture", tex) not in missing:
                        missing.append(("texture", tex))
    return missing


def _triple(v, what: str, src: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(x) for x in (v.split(",") if isinstance(v, str) else v))
    except (TypeError, ValueError, OverflowError):  # OverflowError: a JSON integer past float's range
        vals = ()
    if len(vals) != 3 or not all(np.isfinite(vals)):
        raise InputError(f"{src}: {what} must be three numbers x,y,z, got {v!r}")
    return vals


def parse_triple(text: str, what: str) -> tuple[float, float, float]:
    """'x,y,z' -> (x, y, z); InputError naming the option on bad text."""
    return _triple(text, what, f"--{what}")


def _number(v, what: str, src: str) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError, OverflowError):
        x = float("nan")
    if isinstance(v, bool) or not np.isfinite(x):
        raise InputError(f"{src}: {what} must be a number, got {repr(v)[:40]}")
    return x


def placement_from_dict(d: dict, src: str) -> Placement:
    """A Placement from {"position": [x,y,z], "rotation_deg": [rx,ry,rz], "scale": s, "matrix": 4x4}."""
    if not isinstance(d, dict):
        raise InputError(f"{src}: a placement must be a JSON object, got {type(d).__name__}")
    unknown = set(d) - {"position", "rotation_deg", "rotation", "scale", "matrix"}
    if unknown:
        raise InputError(f"{src}: unknown placement keys {sorted(unknown)}")
    matrix = None
    if "matrix" in d:
        try:
            m = np.asarray(d["matrix"], dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            m = np.full(1, np.nan)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise InputError(f"{src}: matrix must be 4x4 numbers")
        matrix = tuple(map(tuple, m))
    scale = _number(d.get("scale", 1.0), "scale", src)
    if not scale > 0:
        raise InputError(f"{src}: scale must be positive, got {scale}")
    return Placement(
        _triple(d.get("position", (0, 0, 0)), "position", src),
        _triple(d.get("rotation_deg", d.get("rotation", (0, 0, 0))), "rotation", src),
        scale,
        matrix,
    )


def read_placement_json(path: str | Path, obj_paths: list[Path]) -> list[Placement]:
    """Placements for `obj_paths` from a JSON file.

    The file is either one placement object (applies to every OBJ) or a mapping from OBJ file name
    or stem to a placement (OBJs not named get no placement).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as e:
        raise InputError(f"cannot read placement file {path}: {e.strerror}") from e
    except UnicodeDecodeError as e:
        raise InputError(f"placement file {path} is not JSON: not UTF-8 text (byte {e.start})") from e
    except json.JSONDecodeError as e:
        raise InputError(f"placement file {path} is not JSON: {e}") from e
    if isinstance(data, dict) and set(data) <= {"position", "rotation_deg", "rotation", "scale", "matrix"}:
        p = placement_from_dict(data, str(path))
        return [p] * len(obj_paths)
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a placement object or a mapping of OBJ names to placements")
    known = {k for o in obj_paths for k in (o.name, o.stem)}
    for k in data:
        if k not in known:
            raise InputError(f"{path}: placement for {k!r}, which is not among the --virtual objects")
    out = []
    for o in obj_paths:
        d = data.get(o.name, data.get(o.stem))
        out.append(Placement() if d is None else placement_from_dict(d, f"{path} [{o.name}]"))
    return out
