"""A small scene for the renderer tests: two plain-OBJ virtual objects (a blue ball, a red box) and the real
scene's mesh (a floor and a wall), in one world frame (metres, z up)."""

import cv2
import numpy as np
import trimesh

from occlusar.geometry import cam_from_world_looking_at, invert, se3
from occlusar.poses_io import write_tum
from occlusar.render.virtual import load_virtual


def write_obj(folder, name, mesh, kd):
    """A plain OBJ + MTL (one material of diffuse colour kd) of a trimesh mesh; its path."""
    (folder / f"{name}.mtl").write_text(f"newmtl m\nKd {kd[0]} {kd[1]} {kd[2]}\nKs 0.1 0.1 0.1\nNs 20\nd 1\n")
    lines = [f"mtllib {name}.mtl", f"o {name}"] + [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
    lines += ["usemtl m"] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    path = folder / f"{name}.obj"
    path.write_text("\n".join(lines) + "\n")
    return path


def objects_and_real(folder):
    """(the two virtual objects as loaded from their OBJ files written into folder, the real scene's trimesh)."""
    ball = trimesh.creation.icosphere(2, 0.3)
    ball.apply_translation([0.1, 0.0, 0.3])
    box = trimesh.creation.box((0.4, 0.3, 0.5), transform=se3(np.eye(3), [-0.5, 0.3, 0.25]))
    objects = [
        load_virtual(write_obj(folder, "ball", ball, (0.1, 0.35, 0.95))),
        load_virtual(write_obj(folder, "box", box, (0.9, 0.15, 0.1))),
    ]
    floor = trimesh.creation.box((4, 4, 0.1), transform=se3(np.eye(3), [0, 0, -0.05])).subdivide()
    wall = trimesh.creation.box((0.2, 1.0, 0.6), transform=se3(np.eye(3), [0.0, -0.45, 0.3]))
    return objects, trimesh.util.concatenate([floor, wall])


def write_posed_frames(folder, n, width, height):
    """n PNG frames of grey noise in folder/frames and their TUM poses in folder/poses.txt (10 frames a second):
    cameras 2 m out and 1.2 m up, swept over +-0.3 rad about the z axis, looking at (0, 0, 0.2)."""
    (folder / "frames").mkdir()
    rng = np.random.default_rng(0)
    for i in range(n):
        cv2.imwrite(str(folder / "frames" / f"{i:06d}.png"), rng.integers(60, 120, (height, width, 3), dtype=np.uint8))
    cfws = [
        cam_from_world_looking_at([2.0 * np.sin(a), -2.0 * np.cos(a), 1.2], [0, 0, 0.2])
        for a in np.linspace(-0.3, 0.3, n)
    ]
    write_tum(folder / "poses.txt", np.arange(n) / 10.0, [invert(c) for c in cfws])
