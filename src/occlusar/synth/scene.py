"""Procedural scene content: textured floor, back wall and objects; the two virtual objects; camera paths.

World frame: metres, z up, floor at z = 0, back wall at y = WALL_Y facing -y (cameras stand at y < 0).
Every mesh is built with unmerged vertices and planar-projected UVs onto its own procedural texture,
so each surface has unique texture (no tiling) unless the `repeated` variant is asked for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from ..atomic import atomic_path
from ..geometry import world_from_cam_looking_at
from .relief import RELIEF_SEED, relief_parts

WALL_Y = 1.5
SCENE_CENTER = np.array([0.0, 0.25, 0.3])


@dataclass
class SceneMesh:
    """One real object: its name, textured mesh (for rendering) and geometry (for the truth)."""

    name: str
    mesh: trimesh.Trimesh


# ---- textures -----------------------------------------------------------------------------------


def noise_texture(
    rng: np.random.Generator, size: int, kind: str = "rich", base: np.ndarray | None = None
) -> np.ndarray:
    """Procedural RGB texture (size, size, 3) uint8.

    kind: "rich" = multi-scale value noise plus random coloured patches and strokes (SIFT-friendly,
    nowhere repeating); "low" = nearly uniform colour with faint low-frequency shading;
    "repeated" = one small rich tile repeated 8x8 times (a self-similar pattern that confuses matching).
    """
    import cv2

    base = rng.uniform(60, 190, 3) if base is None else np.asarray(base, float)
    if kind == "repeated":
        tile = noise_texture(rng, max(size // 8, 16), "rich", base)
        return np.tile(tile, (8, 8, 1))[:size, :size]
    img = np.zeros((size, size, 3), np.float32)
    octaves = [4, 8, 16, 32, 64, 128, 256] if kind == "rich" else [2, 4]
    amp_total = 0.0
    for k in octaves:
        if k > size:
            break
        amp = (k**-0.35) if kind == "rich" else 1.0
        grid = rng.normal(0, 1, (k, k, 3)).astype(np.float32)
        grid[..., 1:] = 0.55 * grid[..., 1:] + 0.45 * grid[..., :1]  # correlated channels: luminance detail
        img += amp * cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)
        amp_total += amp
    img = base + (70.0 if kind == "rich" else 6.0) * img / amp_total
    if kind == "rich":
        n_patch = int(size * size / 1200)
        for _ in range(n_patch):
            c = tuple(float(v) for v in rng.uniform(0, 255, 3))
            x, y = (int(v) for v in rng.integers(0, size, 2))
            r = int(rng.integers(2, max(3, size // 90)))
            shape = rng.integers(0, 3)
            if shape == 0:
                cv2.circle(img, (x, y), r, c, -1, lineType=cv2.LINE_AA)
            elif shape == 1:
                cv2.rectangle(img, (x, y), (x + r, y + int(rng.integers(2, 2 * r + 3))), c, -1)
            else:
                x2, y2 = x + int(rng.integers(-4 * r, 4 * r)), y + int(rng.integers(-4 * r, 4 * r))
                cv2.line(img, (x, y), (x2, y2), c, int(rng.integers(1, 4)), lineType=cv2.LINE_AA)
    return np.clip(img, 0, 255).astype(np.uint8)


def textured(
    mesh: trimesh.Trimesh, texture: np.ndarray, metallic: float = 0.0, roughness: float = 0.9
) -> trimesh.Trimesh:
    """Copy of `mesh` with unmerged vertices and UVs by planar projection along each face's dominant axis.

    The UVs span the mesh's bounding box, so the whole texture covers the object once (no repeats).
    """
    from PIL import Image

    m = mesh.copy()
    m.unmerge_vertices()
    lo, hi = m.bounds
    span = float(np.max(hi - lo)) or 1.0
    axis = np.abs(m.face_normals).argmax(1)
    uv = np.zeros((len(m.vertices), 2))
    for a in range(3):
        f = np.nonzero(axis == a)[0]
        if len(f) == 0:
            continue
        others = [i for i in range(3) if i != a]
        vid = m.faces[f].ravel()
        uv[vid] = (m.vertices[vid][:, others] - lo[others]) / span
    uv = 0.02 + 0.96 * uv
    mat = trimesh.visual.material.PBRMaterial(
        baseColorTexture=Image.fromarray(texture), metallicFactor=metallic, roughnessFactor=roughness
    )
    m.visual = trimesh.visual.TextureVisuals(uv=uv, material=mat)
    return m


def _quad(corners: np.ndarray, subdiv: int = 1) -> trimesh.Trimesh:
    """Planar quad from 4 corners (counter-clockwise seen from its front side)."""
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    return trimesh.Trimesh(np.asarray(corners, float), faces, process=False)


# ---- the real scene -----------------------------------------------------------------------------

ROOM_BACK_Y = -6.5
"""The room variant's fourth wall, behind the cameras (the side walls stand at x = -5 and 5, the ceiling at z = 3)."""
ROOM_VIDEO_RADIUS = 3.4
"""Distance (m) of the room variant's video path from the scene centre: the objects lie 3-4 m away, the back
wall 4.5-5.5 m, the side walls further (beyond fuse's default --max-depth of 4 m)."""


def build_scene(
    rng: np.random.Generator,
    texture: str = "rich",
    specular: bool = False,
    texture_px: int = 1024,
    room: bool = False,
    furniture: bool = False,
    relief: bool = False,
) -> list[SceneMesh]:
    """Floor, back wall and six objects, each with its own procedural texture; with `room`, also side walls,
    a ceiling and a wall behind the cameras (a closed 10 x 8 x 3 m room), and the floor reaches that wall;
    with `furniture`, also thin objects (see `furniture_parts`: a shelf, a table, a chair); with `relief`, a
    carved panel on the back wall and a bark-like trunk (synth.relief: 0.5-3 cm relief).

    texture: "rich" | "low" | "repeated" (see `noise_texture`); `specular` makes the objects shiny
    (low roughness, some metal), which gives view-dependent highlights. Furniture textures come from their
    own generator, so the rest of the scene (and the photo path drawn from `rng` afterwards) is unchanged.
    """
    objs: list[tuple[str, trimesh.Trimesh]] = []
    y0 = ROOM_BACK_Y if room else -4
    floor = _quad([[-5, y0, 0], [5, y0, 0], [5, WALL_Y, 0], [-5, WALL_Y, 0]])
    wall = _quad([[-5, WALL_Y, 0], [5, WALL_Y, 0], [5, WALL_Y, 3.0], [-5, WALL_Y, 3.0]])
    # both quads are counter-clockwise seen from the cameras: floor faces +z, wall faces -y
    objs += [("floor", floor), ("wall", wall)]

    def box(name, size, xy, yaw_deg=0.0):
        b = trimesh.creation.box(size)
        T = trimesh.transformations.rotation_matrix(np.radians(yaw_deg), [0, 0, 1])
        T[:3, 3] = [xy[0], xy[1], size[2] / 2]
        b.apply_transform(T)
        objs.append((name, b))

    box("box_left", (0.5, 0.4, 0.5), (-0.55, 0.3), 10)
    box("box_tall", (0.3, 0.3, 0.9), (0.65, 0.6), -20)
    box("box_small", (0.25, 0.25, 0.2), (-1.1, -0.35), 35)
    cyl = trimesh.creation.cylinder(radius=0.17, height=0.6, sections=48)
    cyl.apply_translation([0.15, -0.05, 0.3])
    objs.append(("cylinder", cyl))
    sph = trimesh.creation.icosphere(subdivisions=3, radius=0.2)
    sph.apply_translation([1.0, -0.35, 0.2])
    objs.append(("sphere", sph))
    cone = trimesh.creation.cone(radius=0.18, height=0.45, sections=48)
    cone.apply_translation([-0.15, 0.85, 0.0])
    objs.append(("cone", cone))
    if room:  # after the objects, so their textures (drawn from rng in order) stay those of the open scene
        objs += room_walls()

    out = []
    for name, m in objs:
        big = name in ("floor", "wall")
        size = int(texture_px * 2.5) if big else texture_px // 2
        tex = noise_texture(rng, size, texture)
        shiny = specular and not big
        out.append(SceneMesh(name, textured(m, tex, metallic=0.5 if shiny else 0.0, roughness=0.15 if shiny else 0.9)))
    if furniture:
        frng = np.random.default_rng(FURNITURE_SEED)
        for name, m in furniture_parts():
            tex = noise_texture(frng, texture_px // 2, texture)
            out.append(
                SceneMesh(
                    name, textured(m, tex, metallic=0.5 if specular else 0.0, roughness=0.15 if specular else 0.9)
                )
            )
    if relief:
        rrng = np.random.default_rng(RELIEF_SEED + 1)
        for name, m in relief_parts(WALL_Y):
            tex = noise_texture(rrng, texture_px, texture)
            out.append(SceneMesh(name, textured(m, tex)))
    return out


FURNITURE_SEED = 20261215
"""Seed of the furniture textures (own generator: the scene without furniture stays byte for byte the same)."""


def _slab(lo, hi) -> trimesh.Trimesh:
    """Axis-aligned box between corners lo and hi (3,), world frame."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    b = trimesh.creation.box(hi - lo)
    b.apply_translation((lo + hi) / 2)
    return b


def furniture_parts() -> list[tuple[str, trimesh.Trimesh]]:
    """Thin objects: surfaces a few centimetres wide and sides the photo arc sees only at grazing angles.

    - shelf (right, against the back wall): 2 cm side boards and 2 cm shelves at 0.35 / 0.7 / 1.05 m, whose
      tops the cameras (0.9-1.7 m high) see nearly edge-on and whose front edges are 2 cm strips;
    - table (left): a 3 cm top at 0.72 m (its front edge a 3 cm strip, its top grazing from the low photos)
      on four 4 cm legs;
    - chair (front right): 3 cm legs, a 3 cm seat at 0.45 m, two 3 cm back posts and a back rail.
    Each board is its own closed box; names say which piece (`shelf_board_1`, `table_leg_2`, ...).
    """
    parts: list[tuple[str, trimesh.Trimesh]] = []
    # shelf: x 1.05..1.75, depth y 1.2..1.5 (touching the wall), height 1.25
    x0, x1, y0, y1, t = 1.05, 1.75, 1.2, 1.5 - 1e-3, 0.02
    parts += [
        ("shelf_side_left", _slab([x0, y0, 0], [x0 + t, y1, 1.25])),
        ("shelf_side_right", _slab([x1 - t, y0, 0], [x1, y1, 1.25])),
    ]
    for i, z in enumerate((0.35, 0.7, 1.05)):
        parts.append((f"shelf_board_{i}", _slab([x0 + t, y0, z], [x1 - t, y1, z + t])))
    parts.append(("shelf_top", _slab([x0, y0, 1.25], [x1, y1, 1.25 + t])))
    # table: x -1.95..-1.15, y 0.35..0.95, top 0.69..0.72
    tx0, tx1, ty0, ty1, leg = -1.95, -1.15, 0.35, 0.95, 0.04
    parts.append(("table_top", _slab([tx0, ty0, 0.69], [tx1, ty1, 0.72])))
    for i, (x, y) in enumerate(
        (
            (tx0 + 0.03, ty0 + 0.03),
            (tx1 - 0.03 - leg, ty0 + 0.03),
            (tx1 - 0.03 - leg, ty1 - 0.03 - leg),
            (tx0 + 0.03, ty1 - 0.03 - leg),
        )
    ):
        parts.append((f"table_leg_{i}", _slab([x, y, 0], [x + leg, y + leg, 0.69])))
    # chair: seat x 1.35..1.8, y -0.55..-0.1, at 0.42..0.45; back on the +y side
    cx0, cx1, cy0, cy1, cl = 1.35, 1.8, -0.55, -0.1, 0.03
    parts.append(("chair_seat", _slab([cx0, cy0, 0.42], [cx1, cy1, 0.45])))
    for i, (x, y) in enumerate(((cx0, cy0), (cx1 - cl, cy0), (cx1 - cl, cy1 - cl), (cx0, cy1 - cl))):
        parts.append((f"chair_leg_{i}", _slab([x, y, 0], [x + cl, y + cl, 0.42])))
    for i, x in enumerate((cx0, cx1 - cl)):
        parts.append((f"chair_post_{i}", _slab([x, cy1 - cl, 0.45], [x + cl, cy1, 0.9])))
    parts.append(("chair_rail", _slab([cx0 + cl, cy1 - cl, 0.8], [cx1 - cl, cy1, 0.88])))
    return parts


def room_walls() -> list[tuple[str, trimesh.Trimesh]]:
    """The room variant's side walls, ceiling and wall behind the cameras, each facing into the room."""
    b, f, h = ROOM_BACK_Y, WALL_Y, 3.0
    return [
        ("wall_left", _quad([[-5, b, 0], [-5, f, 0], [-5, f, h], [-5, b, h]])),  # faces +x
        ("wall_right", _quad([[5, f, 0], [5, b, 0], [5, b, h], [5, f, h]])),  # faces -x
        ("wall_behind", _quad([[5, b, 0], [-5, b, 0], [-5, b, h], [5, b, h]])),  # faces +y
        ("ceiling", _quad([[-5, b, h], [-5, f, h], [5, f, h], [5, b, h]])),
    ]  # faces -z


def scene_geometry(meshes: list[SceneMesh]) -> trimesh.Trimesh:
    """All real surfaces as one untextured mesh (vertices merged), world frame."""
    parts = [trimesh.Trimesh(m.mesh.vertices, m.mesh.faces, process=False) for m in meshes]
    g = trimesh.util.concatenate(parts)
    g.merge_vertices()
    return g


MARKER_CENTER_XY = (-0.35, -0.85)
"""Where the printed marker lies on the floor: in front of the objects, seen by every photo of the arc."""
MARKER_YAW_DEG = 15.0
MARKER_LIFT = 0.001
"""The marker's paper lies this far above the floor (metres): no depth fighting with the floor."""


def marker_mesh(
    size: float,
    marker_id: int = 0,
    dictionary: str = "4x4_50",
    px: int = 512,
    center_xy=MARKER_CENTER_XY,
    yaw_deg: float = MARKER_YAW_DEG,
) -> tuple[SceneMesh, np.ndarray]:
    """A printed ArUco marker lying on the floor: its textured paper and the black square's corners.

    size : side of the black square in metres (what `--marker-size` means); the paper adds a white
    half-side margin all round. The square's edges fall on texel 256 and 768 of a 1024 texture, on the
    grid of every mipmap level the renderer samples: a misaligned level's 2x2 averaging would move them. Returns the mesh and the corners (4, 3), world frame, in OpenCV's
    order (the marker's top-left, top-right, bottom-right, bottom-left; its top faces +y rotated by yaw).
    """
    import cv2
    from PIL import Image

    aruco = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, "DICT_" + dictionary.upper()))
    img = cv2.aruco.generateImageMarker(aruco, marker_id, px)
    pad = px // 2
    img = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    img = np.repeat((55 + img.astype(np.float32) * (200 / 255)).astype(np.uint8)[..., None], 3, axis=2)
    a = np.radians(yaw_deg)
    ex, ey = np.array([np.cos(a), np.sin(a), 0.0]), np.array([-np.sin(a), np.cos(a), 0.0])
    c = np.array([center_xy[0], center_xy[1], MARKER_LIFT])

    def quad(h):  # top-left, top-right, bottom-right, bottom-left seen from above (+z)
        return np.array([c - h * ex + h * ey, c + h * ex + h * ey, c + h * ex - h * ey, c - h * ex - h * ey])

    paper = quad(size)
    mesh = trimesh.Trimesh(paper, np.array([[3, 2, 1], [3, 1, 0]]), process=False)  # counter-clockwise from +z
    mat = trimesh.visual.material.PBRMaterial(
        baseColorTexture=Image.fromarray(img), metallicFactor=0.0, roughnessFactor=0.9
    )
    mesh.visual = trimesh.visual.TextureVisuals(uv=np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float), material=mat)
    return SceneMesh("marker", mesh), quad(0.5 * size)


# ---- virtual objects ----------------------------------------------------------------------------

VIRTUAL = {
    # name: (colour RGB 0-1, builder); object_behind stands behind box_left and sticks out above and to
    # the right of it; object_front sits on the floor in front of the cylinder.
    "object_behind": (0.9, 0.15, 0.1),
    "object_front": (0.1, 0.35, 0.95),
}


def build_virtual() -> dict[str, trimesh.Trimesh]:
    """The virtual objects in world coordinates: one partly behind a real object, one in front."""
    behind = trimesh.creation.box((0.28, 0.22, 0.75))
    behind.apply_translation([-0.3, 0.72, 0.375])
    front = trimesh.creation.icosphere(subdivisions=3, radius=0.13)
    front.apply_translation([0.3, -0.75, 0.13])
    out = {}
    for name, m in (("object_behind", behind), ("object_front", front)):
        c = np.array(VIRTUAL[name])
        m.visual = trimesh.visual.ColorVisuals(m, face_colors=np.tile(np.r_[c * 255, 255], (len(m.faces), 1)))
        out[name] = m
    return out


def write_obj_with_mtl(mesh: trimesh.Trimesh, path, color) -> None:
    """Write a mesh as OBJ (v, vn, f) with a one-material .mtl next to it (diffuse colour `color`)."""
    from pathlib import Path

    path = Path(path)
    mtl = path.with_suffix(".mtl")
    name = path.stem
    with atomic_path(mtl) as tmp:
        tmp.write_text(
            f"newmtl {name}\nKa 0 0 0\nKd {color[0]:.4f} {color[1]:.4f} {color[2]:.4f}\n"
            "Ks 0.1 0.1 0.1\nNs 20\nd 1\nillum 2\n"
        )
    lines = [
        f"# occlusar synthetic virtual object {name} (world frame, metres, z up)",
        f"mtllib {mtl.name}",
        f"o {name}",
    ]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertex_normals]
    lines.append(f"usemtl {name}")
    lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in mesh.faces + 1]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


# ---- cameras ------------------------------------------------------------------------------------


def photo_path(
    rng: np.random.Generator, n: int, radius: float = 3.0, heights=(0.9, 1.7), arc_deg: float = 130.0
) -> list[np.ndarray]:
    """world_from_cam of `n` photos on an arc in front of the wall at two heights, looking at the centre."""
    out = []
    per = [n - n // 2, n // 2]
    for level, (h, k) in enumerate(zip(heights, per)):
        if k == 0:
            continue
        angles = np.linspace(-arc_deg / 2, arc_deg / 2, k) + (level * arc_deg / max(k, 1) / 2)
        for a in np.radians(angles):
            c = np.array([radius * np.sin(a), -radius * np.cos(a), h]) + rng.normal(0, 0.03, 3)
            out.append(world_from_cam_looking_at(c, SCENE_CENTER + rng.normal(0, 0.05, 3)))
    return out


def video_path(n: int, radius: float = 2.4, height: float = 1.15, arc_deg: float = 70.0) -> list[np.ndarray]:
    """world_from_cam of `n` video frames: a smooth eased sweep across the scene with a gentle bob.

    Along it the cylinder and box_left slide across the virtual objects, so their occlusion changes.
    """
    out = []
    for i in range(n):
        s = i / max(n - 1, 1)
        e = 0.5 - 0.5 * np.cos(np.pi * s)  # ease in/out: smooth start and stop
        a = np.radians(-arc_deg / 2 + arc_deg * e)
        c = np.array([radius * np.sin(a), -radius * np.cos(a), height + 0.12 * np.sin(2 * np.pi * s)])
        target = SCENE_CENTER + np.array([0.25 * np.sin(np.pi * s), 0.0, 0.05 * np.cos(2 * np.pi * s)])
        out.append(world_from_cam_looking_at(c, target))
    return out
