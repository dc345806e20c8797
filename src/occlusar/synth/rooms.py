"""A large furnished room photographed from a walk around it, the photos written in a random order.

For scaling runs (hundreds of photos): a closed room of `ROOM_SIZE` metres (four walls, floor, ceiling) with
furniture along the walls and in the middle, every surface with its own rich procedural texture (SIFT-friendly,
nowhere repeating). The cameras walk closed loops inside the room looking outwards at the walls, slightly
downwards, at heights between 1.05 and 1.75 m (60 photos per walk, more walks for more photos); photo i of
the walk is written as `IMG_<p(i)>.jpg` with `p` a seeded permutation and no capture time in its EXIF, so
neither the file names nor EXIF give the capture order (what a user's unordered photo set looks like to the
matcher).

Layout written under OUT: photos/IMG_####.jpg (EXIF focal as the other generator writes it),
truth/scene.ply (all real surfaces, world frame, metres, z up), truth/photos_world_from_cam.json
({name: (4, 4) world_from_cam, OpenCV camera axes}), truth/intrinsics.json (K in COLMAP's pixel convention),
truth/walk_order.json (names in capture order), truth/config.json.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh

from ..atomic import atomic_path, write_json
from ..console import progress
from ..geometry import invert, world_from_cam_looking_at
from ..view.offscreen import Renderer
from .generate import _K, _add_lights, _exif
from .scene import SceneMesh, _quad, noise_texture, scene_geometry, textured

log = logging.getLogger(__name__)

ROOM_SIZE = (12.0, 8.0, 3.0)
"""Room extent in metres along x, y and z; centred on x = y = 0, the floor at z = 0."""


@dataclass(frozen=True)
class RoomConfig:
    """Options of the large-room generator."""

    seed: int = 0
    n_photos: int = 100
    width: int = 400
    height: int = 300
    focal: float = 0.80893
    """Focal length in units of the photo width (about 63 degrees horizontal field of view)."""
    shuffle: bool = True
    """Write the photos in a random order (file names carry no capture order)."""
    texture_px: int = 1024
    jpeg_quality: int = 92


def room_meshes(rng: np.random.Generator, texture_px: int = 1024) -> list[SceneMesh]:
    """Walls, floor, ceiling and furniture of the room, each textured (world frame, metres, z up)."""
    X, Y, H = ROOM_SIZE[0] / 2, ROOM_SIZE[1] / 2, ROOM_SIZE[2]
    # every quad counter-clockwise seen from inside the room
    parts = [
        ("floor", _quad([[-X, -Y, 0], [X, -Y, 0], [X, Y, 0], [-X, Y, 0]])),
        ("ceiling", _quad([[-X, -Y, H], [-X, Y, H], [X, Y, H], [X, -Y, H]])),
        ("wall_north", _quad([[-X, Y, 0], [X, Y, 0], [X, Y, H], [-X, Y, H]])),
        ("wall_south", _quad([[X, -Y, 0], [-X, -Y, 0], [-X, -Y, H], [X, -Y, H]])),
        ("wall_east", _quad([[X, Y, 0], [X, -Y, 0], [X, -Y, H], [X, Y, H]])),
        ("wall_west", _quad([[-X, -Y, 0], [-X, Y, 0], [-X, Y, H], [-X, -Y, H]])),
    ]
    furniture = []
    for k in range(18):  # along the walls: boxes of cupboard to table size
        side = k % 4
        t = rng.uniform(-0.8, 0.8)
        size = rng.uniform([0.4, 0.4, 0.3], [1.2, 0.7, 1.6])
        if side < 2:
            xy = (t * (X - 1.0), (Y - 0.2 - size[1] / 2) * (1 if side == 0 else -1))
        else:
            xy = ((X - 0.2 - size[1] / 2) * (1 if side == 2 else -1), t * (Y - 1.0))
        furniture.append((f"box_{k:02d}", _box(size, xy, 90.0 * (side >= 2) + rng.uniform(-8, 8))))
    for k in range(4):  # a few objects in the middle, inside the camera loop
        size = rng.uniform([0.3, 0.3, 0.4], [0.6, 0.6, 1.0])
        xy = rng.uniform([-1.2, -0.6], [1.2, 0.6])
        furniture.append((f"middle_{k}", _box(size, xy, rng.uniform(0, 90))))
    out = []
    for name, m in parts + furniture:
        big = not name.startswith(("box", "middle"))
        tex = noise_texture(rng, 2 * texture_px if big else texture_px // 2, "rich")
        out.append(SceneMesh(name, textured(m, tex)))
    return out


def _box(size, xy, yaw_deg: float) -> trimesh.Trimesh:
    b = trimesh.creation.box(size)
    T = trimesh.transformations.rotation_matrix(np.radians(yaw_deg), [0, 0, 1])
    T[:3, 3] = [xy[0], xy[1], size[2] / 2]
    b.apply_transform(T)
    return b


PER_LOOP = 60
"""Photos per walk around the room (6 degrees apart): the photo spacing does not depend on the set's size."""
LOOPS = ((1.0, 1.45), (0.7, 1.75), (0.85, 1.15), (0.55, 1.3), (0.95, 1.65), (0.65, 1.05))
"""(scale of the loop's ellipse, camera height in metres) of the successive walks around the room."""


def walk_poses(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """world_from_cam (4, 4) of `n` photos in capture order, looking outwards from walks around the room.

    Each walk is an ellipse (semi-axes 3.2 x 1.8 m times the loop's scale, see LOOPS) about the room centre
    with PER_LOOP photos; a set of fewer photos covers an arc of the first walk, a larger one walks again
    closer in, at another height, starting a few degrees further on. Each camera looks away from the centre,
    12-20 degrees down, with a little yaw and position jitter.
    """
    out = []
    for i in range(n):
        loop, k = divmod(i, PER_LOOP)
        scale, height = LOOPS[loop % len(LOOPS)]
        a = 2 * np.pi * (k + 0.37 * loop) / PER_LOOP
        c = np.array([3.2 * scale * np.cos(a), 1.8 * scale * np.sin(a), height]) + rng.normal(0, 0.03, 3)
        yaw = a + rng.normal(0, np.radians(6))
        d = np.array([np.cos(yaw), np.sin(yaw), -np.tan(np.radians(rng.uniform(12, 20)))])
        out.append(world_from_cam_looking_at(c, c + d))
    return out


def generate_room(out_dir: str | Path, cfg: RoomConfig = RoomConfig(), force: bool = False) -> list[Path]:
    """Render the room's photos and truth into `out_dir` (layout: module docstring); returns the photo paths.

    A folder holding a finished scene of the same config is kept as it is unless `force`.
    """
    from PIL import Image

    out = Path(out_dir)
    truth = out / "truth"
    done = truth / "walk_order.json"
    if (
        not force
        and done.exists()
        and (truth / "config.json").exists()
        and json.loads((truth / "config.json").read_text()) == json.loads(json.dumps(asdict(cfg)))
    ):
        return sorted((out / "photos").glob("IMG_*.jpg"))
    t0 = time.perf_counter()
    done.unlink(missing_ok=True)
    (out / "photos").mkdir(parents=True, exist_ok=True)
    truth.mkdir(exist_ok=True)
    rng = np.random.default_rng(cfg.seed)
    meshes = room_meshes(rng, cfg.texture_px)
    with atomic_path(truth / "scene.ply") as tmp:
        scene_geometry(meshes).export(tmp)
    K = _K(cfg.width, cfg.height, cfg.focal)
    poses = walk_poses(rng, cfg.n_photos)
    perm = rng.permutation(cfg.n_photos) if cfg.shuffle else np.arange(cfg.n_photos)
    names = [f"IMG_{int(p):04d}.jpg" for p in perm]
    exif = _exif(cfg.width, cfg.height, K[0, 0])
    renderer = Renderer(cfg.width, cfg.height)
    paths, world_from_cam = [], {}
    try:
        for m in meshes:
            renderer.add_mesh(m.name, m.mesh)
        _add_lights(renderer)
        for name, T in progress(list(zip(names, poses)), len(names), "room photos", "img"):
            rgb, _ = renderer.render(K, invert(T), cfg.width, cfg.height, light=0.0)
            with atomic_path(out / "photos" / name) as tmp:
                Image.fromarray(rgb).save(tmp, format="JPEG", quality=cfg.jpeg_quality, exif=exif)
            paths.append(out / "photos" / name)
            world_from_cam[name] = T.tolist()
    finally:
        renderer.close()
    write_json(truth / "photos_world_from_cam.json", world_from_cam)
    write_json(
        truth / "intrinsics.json",
        {
            "photos": {"width": cfg.width, "height": cfg.height, "K": K.tolist()},
            "convention": "COLMAP/pyrender: pixel centre at (c+0.5, r+0.5)",
        },
    )
    write_json(truth / "config.json", asdict(cfg))
    write_json(done, names)
    log.info("room scene in %s: %d photos, %.1f s", out, len(paths), time.perf_counter() - t0)
    return sorted(paths)
