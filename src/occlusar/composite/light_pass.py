"""The light of the composite: the objects shaded by the scene's light, their shadows on the real scene.

`resolve_light(spec, light_dir, ws_root)` turns `--light auto|headlight|FILE` and `--light-dir x,y,z` into
a SceneLight (None: the fixed headlight); `LightPass` is the per-frame pass (`composite.passes`): at the
start it gives the run's renderer the light (`light.shading.ShaderLight`) and computes the shadow maps
(`composite.shadows`); before each frame is blended it darkens the plate where the objects' shadows fall.
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..geometry import invert
from ..light.model import GAMMA, KeyLight, SceneLight, headlight, luminance, parse_direction, read_light
from ..light.shading import ShaderLight
from ..view.raycast import MeshCaster
from .passes import FramePass, FrameState, PassRun
from .shadows import ShadowMaps, rigid

log = logging.getLogger(__name__)

LIGHT_FILE = "light.json"
SHADOW_STEP = 3
"""The shadows are computed on a grid this many times coarser than the frame (they are soft), then resized."""
QUANTUM = 32
"""The shadow region's rectangle grows to a multiple of this (fewer framebuffer reallocations)."""


def resolve_light(spec: str, light_dir: str | None, ws_root: Path | None) -> tuple[SceneLight | None, str]:
    """The light to composite with and where it came from; None = the fixed headlight.

    spec: "auto" (WS/light.json when the workspace has one, else the headlight), "headlight", or a
    light.json file; `light_dir` ("x,y,z", towards the light, world frame) replaces the key's direction
    (a directional key of twice the ambient is added when there is none). InputError (one line) on an
    unreadable file or a bad direction.
    """
    direction = parse_direction(light_dir) if light_dir is not None else None
    light, source = None, "headlight"
    if spec == "auto":
        path = Path(ws_root) / LIGHT_FILE if ws_root is not None else None
        if path is not None and path.is_file():
            light, source = read_light(path), str(path)
    elif spec != "headlight":
        light, source = read_light(spec), str(spec)
    if direction is None:
        return light, source
    light = light or headlight()
    if light.keys:
        k = light.keys[0]
        key = KeyLight(
            "directional",
            tuple(direction),
            k.colour,
            k.intensity,
            size=k.size if k.kind != "point" else 0.02,
            confidence=1.0,
        )
    else:
        key = KeyLight(
            "directional", tuple(direction), (1.0, 1.0, 1.0), 2.0 * float(luminance(light.ambient_mean)), size=0.02
        )
    return replace(light, keys=(key,) + tuple(light.keys[1:])).with_relative(), f"{source} + --light-dir"


class LightPass(FramePass):
    """Shading by `light` (None: keep the headlight) and, with `shadows`, the shadows on the plate."""

    name = "light"

    def __init__(self, light: SceneLight | None, source: str, shadows: bool = True):
        self.light, self.source, self.shadows = light, source, shadows
        self.maps = None
        self.frames = self.darkened = self.objects_shadowed = 0
        self.seconds = 0.0

    def start(self, run: PassRun) -> None:
        occ = run.setup.occ
        if self.light is not None:
            occ.lambert = ShaderLight(self.light)
            self.ambient_only = ShaderLight(replace(self.light, keys=()))
        if not self.shadows:
            return
        if not occ.has_scene:  # no occlusion: no scene to cast on
            return
        if run.setup.warp is not None:
            log.warning("shadows are drawn for pinhole cameras only (this video has lens distortion): not drawn")
            return
        t0 = time.perf_counter()
        self.occ, self.znear, self.zfar = occ, occ.znear, occ.zfar
        bounds = np.asarray(run.occluder.bounds)
        self.half = (max(run.width // SHADOW_STEP, 1), max(run.height // SHADOW_STEP, 1))
        self.chunks = [n for n, _ in occ.scene_chunks]
        self.maps = ShadowMaps(
            self._map_depth,
            occ.names,
            self.chunks,
            np.concatenate(occ.object_hulls),
            self.light or headlight(),
            float(np.linalg.norm(bounds[1] - bounds[0])),
        )
        self.reach = self.maps.reach_points()
        self.real_shadow_on_objects = self.light is not None and _any_in_real_shadow(self.maps, run.objects)

        # per frame the surface points come from ray casts on a coarse grid: a depth render costs llvmpipe
        # a fixed ~50 ms a call, casting the grid a fraction of it
        self.scene_rays = MeshCaster.from_trimesh(run.occluder)
        self.object_rays = MeshCaster.from_trimesh(_objects_mesh(run.objects)) if self.real_shadow_on_objects else None
        self.K, self.size = np.asarray(run.K, np.float64), (run.width, run.height)
        self.seconds += time.perf_counter() - t0
        self.setup_s = time.perf_counter() - t0

    def _map_depth(self, view, names) -> np.ndarray:
        self.occ._set_scene_pose(np.eye(4))  # the depth-mask pass scales it per frame (its depth bias)
        return self.occ.renderer.render_depth(
            view.K, view.cam_from_world, view.size, view.size, only=names, znear=view.znear, zfar=view.zfar
        )

    def _roi(self, cfw: np.ndarray):
        """The image rectangle (x0, y0, x1, y1) the shadows can reach at this pose, None if outside."""
        w, h = self.size
        if len(self.reach) == 0:
            return None
        Xc = self.reach @ cfw[:3, :3].T + cfw[:3, 3]
        if np.all(Xc[:, 2] <= 0):
            return None
        if np.any(Xc[:, 2] <= 1e-6):
            return 0, 0, w, h
        uv = Xc[:, :2] / Xc[:, 2:] * [self.K[0, 0], self.K[1, 1]] + [self.K[0, 2], self.K[1, 2]]
        x0, y0 = np.floor(uv.min(0)).astype(int) - 2
        x1, y1 = np.ceil(uv.max(0)).astype(int) + 2
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1 <= x0 or y1 <= y0:
            return None
        x1 = min(x0 + -(-(x1 - x0) // QUANTUM) * QUANTUM, w)
        y1 = min(y0 + -(-(y1 - y0) // QUANTUM) * QUANTUM, h)
        return x0, y0, x1, y1

    def before(self, frame: FrameState) -> None:
        if self.maps is None or frame.cam_from_world is None:
            return
        t0 = time.perf_counter()
        self.frames += 1
        cfw = frame.cam_from_world
        roi = self._roi(cfw)
        if roi is not None:
            self._darken(frame, cfw, roi)
        self.seconds += time.perf_counter() - t0

    def _darken(self, frame: FrameState, cfw: np.ndarray, roi) -> None:
        """Darken frame.rgb inside roi: the factor is computed on a coarser grid (SHADOW_STEP) on
        the scene mesh's depth there and resized to the frame's pixels."""
        import cv2

        W, H = self.size
        K = self.K.copy()
        K[0] *= self.half[0] / W
        K[1] *= self.half[1] / H  # COLMAP convention: scaling K scales the pixel grid, corner at the origin
        x0, y0, x1, y1 = roi
        hx0, hy0 = x0 * self.half[0] // W, y0 * self.half[1] // H
        hx1, hy1 = -(-x1 * self.half[0] // W), -(-y1 * self.half[1] // H)
        x0, y0 = hx0 * W // self.half[0], hy0 * H // self.half[1]  # the crop on the half grid, in frame pixels
        x1, y1 = min(-(-hx1 * W // self.half[0]), W), min(-(-hy1 * H // self.half[1]), H)
        w, h = hx1 - hx0, hy1 - hy0
        K[0, 2] -= hx0
        K[1, 2] -= hy0
        gy, gx = np.mgrid[0:h, 0:w]
        d = np.c_[(gx.ravel() + 0.5 - K[0, 2]) / K[0, 0], (gy.ravel() + 0.5 - K[1, 2]) / K[1, 1], np.ones(w * h)]
        wfc = invert(cfw)
        dirs = rigid(d, wfc) - wfc[:3, 3]
        t, _ = self.scene_rays.cast(np.broadcast_to(wfc[:3, 3], dirs.shape), dirs)  # t = depth (camera z = 1)
        hit = np.nonzero(np.isfinite(t))[0]
        if len(hit) == 0:
            return
        vy, vx = gy.ravel()[hit], gx.ravel()[hit]
        f = self.maps.factor(wfc[:3, 3] + dirs[hit] * t[hit, None])
        if not np.any(f < 0.998):
            return
        full = np.ones((h, w, 3), np.float32)
        full[vy, vx] = f
        full = cv2.resize(full, (x1 - x0, y1 - y0), interpolation=cv2.INTER_LINEAR)
        patch = frame.rgb[y0:y1, x0:x1].astype(np.float32) * full ** (1.0 / GAMMA)
        rgb = frame.rgb.copy()
        rgb[y0:y1, x0:x1] = np.clip(patch + 0.5, 0, 255).astype(np.uint8)
        frame.rgb = rgb
        self.darkened += 1

    def after(self, frame: FrameState) -> None:
        """The real scene's shadow on the objects: their visible pixels that the scene hides from the key
        light show their ambient-lit colour (an ambient-only render of the objects at this pose)."""
        if self.maps is None or not self.real_shadow_on_objects or frame.mask is None or frame.cam_from_world is None:
            return
        t0 = time.perf_counter()
        ys, xs = np.nonzero(frame.mask)
        if len(xs):
            self._shade_objects(frame, ys, xs)
        self.seconds += time.perf_counter() - t0

    def _shade_objects(self, frame: FrameState, ys: np.ndarray, xs: np.ndarray) -> None:
        cfw = frame.cam_from_world
        wfc = invert(cfw)
        d = np.c_[(xs + 0.5 - self.K[0, 2]) / self.K[0, 0], (ys + 0.5 - self.K[1, 2]) / self.K[1, 1], np.ones(len(xs))]
        dirs = rigid(d, wfc) - wfc[:3, 3]
        t, _ = self.object_rays.cast(np.broadcast_to(wfc[:3, 3], dirs.shape), dirs)
        ok = np.isfinite(t)
        shadowed = np.zeros(len(xs), bool)
        shadowed[ok] = self.maps.in_real_shadow(wfc[:3, 3] + dirs[ok] * t[ok, None])
        if not shadowed.any():  # nothing to redraw: no render this frame
            return
        ys, xs = ys[shadowed], xs[shadowed]
        x0, y0, x1, y1 = xs.min(), ys.min(), xs.max() + 1, ys.max() + 1
        K = self.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        rgba, depth = self.occ.renderer.render_rgba(
            K, cfw, x1 - x0, y1 - y0, only=self.occ.names, lambert=self.ambient_only, znear=self.znear, zfar=self.zfar
        )
        ly, lx = ys - y0, xs - x0
        full = (rgba[ly, lx, 3] == 255) & (depth[ly, lx] > 0)  # inside the objects (edges keep their blend)
        ly, lx = ly[full], lx[full]
        if len(lx):
            out = frame.out.copy()
            out[ly + y0, lx + x0] = rgba[ly, lx, :3]
            frame.out = out
            self.objects_shadowed += 1

    def finish(self) -> dict:
        out = {
            "source": self.source,
            "key": None,
            "shadows": self.maps is not None,
            "frames_darkened": self.darkened,
            "frames_objects_in_real_shadow": self.objects_shadowed,
            "seconds": round(self.seconds, 3),
        }
        if self.light is not None and self.light.keys:
            k = self.light.keys[0]
            out["key"] = {
                "kind": k.kind,
                "direction": np.round(k.direction, 4).tolist(),
                "relative_to_ambient": k.relative_to_ambient,
            }
        return out


def _any_in_real_shadow(maps: ShadowMaps, objects: list, samples: int = 3000) -> bool:
    """Whether the scene keeps the key light from any part of the objects (sampled on their surfaces; the
    objects and the light are static, so frames need the test only when this is true)."""
    import trimesh

    if maps.key_view is None:
        return False
    for o in objects:
        for g in o.scene.dump():
            if not isinstance(g, trimesh.Trimesh) or len(g.faces) == 0:
                continue
            pts, _ = trimesh.sample.sample_surface(g, samples, seed=0)
            pts = rigid(np.asarray(pts, np.float64), np.asarray(o.world_from_object, np.float64))
            if maps.in_real_shadow(pts).any():
                return True
    return False


def _objects_mesh(objects: list):
    """The objects' triangles as one trimesh, world frame."""
    import trimesh

    parts = []
    for o in objects:
        for g in o.scene.dump():
            if isinstance(g, trimesh.Trimesh) and len(g.faces):
                m = g.copy()
                m.apply_transform(np.asarray(o.world_from_object, np.float64))
                parts.append(m)
    return trimesh.util.concatenate(parts)
