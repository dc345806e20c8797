"""A small textured synthetic scene with exact geometry: ring of photos and a smooth video, rendered here."""

from __future__ import annotations

import numpy as np
import pytest

from occlusar.camera import Camera
from occlusar.geometry import cam_from_world_looking_at
from tests.cli_runner import run_cli_process


def run_occlusar(*args, timeout=300, cwd=None):
    """`python -m occlusar ARGS...` in a subprocess: (returncode, stdout, stderr)."""
    p = run_cli_process(*args, cwd=cwd, timeout=timeout)
    return p.returncode, p.stdout, p.stderr


def error_line(stderr):
    """The one-line error a failing command ends with (and no traceback)."""
    assert "Traceback" not in stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert lines and lines[-1].startswith("error: ")
    return lines[-1]


def _texture(rng, size=512):
    import cv2

    img = np.zeros((size, size, 3), np.float32)
    for s in (2, 5, 11, 23):
        n = rng.random((size // s + 1, size // s + 1, 3)).astype(np.float32)
        img += cv2.resize(n, (size, size), interpolation=cv2.INTER_CUBIC)
    lo, hi = np.percentile(img, 2), np.percentile(img, 98)
    return (255 * np.clip((img - lo) / (hi - lo), 0, 1)).astype(np.uint8)


def _quad(o, u, v, tex):
    import trimesh
    from PIL import Image

    o, u, v = (np.asarray(a, float) for a in (o, u, v))
    verts = np.array([o, o + u, o + u + v, o + v])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    vis = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex))
    return trimesh.Trimesh(verts, [[0, 1, 2], [0, 2, 3]], visual=vis, process=False)


def _box(center, size, rng):
    c, s = np.asarray(center, float), np.asarray(size, float) / 2
    x, y, z = np.diag(s * 2)
    lo = c - s
    faces = [  # (origin, u, v) with u x v pointing outward
        (lo, y, x),
        (lo + [0, 0, 2 * s[2]], x, y),
        (lo, x, z),
        (lo + [0, 2 * s[1], 0], z, x),
        (lo, z, y),
        (lo + [2 * s[0], 0, 0], y, z),
    ]
    return [_quad(o, u, v, _texture(rng, 256)) for o, u, v in faces]


def make_scene(seed: int = 0):
    """A trimesh.Scene: textured ground 6x6 m and four textured boxes around the origin (metres, z up)."""
    import trimesh

    rng = np.random.default_rng(seed)
    parts = [_quad([-3, -3, 0], [6, 0, 0], [0, 6, 0], _texture(rng, 1024))]
    for c, s in [
        ((0, 0, 0.4), (0.8, 0.6, 0.8)),
        ((1.0, 0.8, 0.3), (0.5, 0.5, 0.6)),
        ((-0.9, 0.6, 0.5), (0.4, 0.7, 1.0)),
        ((0.3, -1.0, 0.25), (0.9, 0.4, 0.5)),
    ]:
        parts += _box(c, s, rng)
    scene = trimesh.Scene()
    for i, p in enumerate(parts):
        scene.add_geometry(p, geom_name=f"part{i}")
    return scene


class SynthData:
    """Photos (ring, radius 3.2 m) and a video (arc, radius 2.6 m) with true cam_from_world."""

    def __init__(self, n_photos=12, n_frames=60, w=640, h=480, seed=0):
        from occlusar.view.offscreen import Renderer

        self.w, self.h = w, h
        # COLMAP's pixel convention (top-left pixel centre at 0.5), as the renderer, SfM and the tracker use.
        self.K = np.array([[520.0, 0, w / 2], [0, 520.0, h / 2], [0, 0, 1]])
        self.camera = Camera.from_K(self.K, w, h)
        self.scene = make_scene(seed)
        target = np.array([0, 0, 0.3])
        self.photo_cfw = [
            cam_from_world_looking_at([3.2 * np.cos(a), 3.2 * np.sin(a), 1.6 + 0.4 * (i % 2)], target)
            for i, a in enumerate(np.linspace(0, 2 * np.pi, n_photos, endpoint=False))
        ]
        ang = np.linspace(0.2, 1.6, n_frames)
        self.video_cfw = [
            cam_from_world_looking_at(
                [2.6 * np.cos(a), 2.6 * np.sin(a), 1.3 + 0.2 * np.sin(3 * a)], target + [0.2 * np.sin(2 * a), 0, 0]
            )
            for a in ang
        ]
        self.distance = 2.6  # camera to scene centre, for relative position errors
        with Renderer(w, h) as r:
            r.add_mesh("scene", self.scene)
            self.photos = [r.render(self.K, T, w, h, flat=True) for T in self.photo_cfw]
            self.frames = [r.render(self.K, T, w, h, flat=True)[0] for T in self.video_cfw]

    def views(self):
        return [
            {"name": f"photo_{i:03d}.png", "rgb": rgb, "depth": d, "K": self.K, "cam_from_world": T}
            for i, ((rgb, d), T) in enumerate(zip(self.photos, self.photo_cfw))
        ]


@pytest.fixture(scope="session")
def synth():
    return SynthData()


@pytest.fixture(scope="session")
def synth_factory():
    """SynthData itself, for tests that need another scene (importlib mode: conftest is not importable)."""
    return SynthData


@pytest.fixture(scope="session")
def synth_map(synth):
    """The tracking map of `synth`'s photos with their exact depth (track.map_from_views)."""
    from occlusar.track import map_from_views

    return map_from_views(synth.views())
