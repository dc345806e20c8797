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
from .passes import FramePass, FrameState, PassRun
from .shadows import ShadowMaps, rigid

log = logging.getLogger(__name__)

LIGHT_FILE = "light.json"
SHADOW_STEP = 3
"""The shadows are computed on a grid this many times coarser than the frame (they are soft), then resized."""
SHADOW_PAD = 8
"""Pixels added around the shadowed samples' image when the objects' shadowed part is redrawn."""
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
        t0 = time.perf_counter()
        self.occ, self.znear, self.zfar = occ, occ.znear, occ.zfar
        # with lens distortion the shadows are computed on the renderer's pinhole canvas, then resampled into
        # the frame's pixels (`LensWarp.map`)
        self.warp = run.setup.warp
        width, height = (run.width, run.height) if self.warp is None else self.warp.canvas_size
        bounds = np.asarray(run.occluder.bounds)
        self.half = (max(width // SHADOW_STEP, 1), max(height // SHADOW_STEP, 1))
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
        # points of the objects' surfaces the real scene keeps the key light from (static: objects and light
        # do not move); a frame redraws only where these are seen
        self.shadowed_samples = _in_real_shadow(self.maps, run.objects) if self.light is not None else np.zeros((0, 3))
        self.real_shadow_on_objects = len(self.shadowed_samples) > 0
        if self.real_shadow_on_objects and self.warp is not None:
            log.warning(
                "the real scene's shadow on the virtual objects is drawn for pinhole cameras only (this video has "
                "lens distortion): the objects stay lit there"
            )
            self.real_shadow_on_objects = False
        # per frame the surface points come from depth renders of the run's renderer on a coarse grid (no
        # ray-casting scene: its BVH, and Open3D's import where nothing else needs it, cost seconds a run)
        self.K = np.asarray(run.K if self.warp is None else self.warp.canvas_K, np.float64)
        self.size = (width, height)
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
        Xc = rigid(self.reach, cfw)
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
        self.occ._set_scene_pose(np.eye(4))  # the depth-mask pass sets its own pose (its depth bias) per frame
        chunks = self.occ._chunks_in(
            (x0, y0, x1, y1), cfw
        )  # the scene's chunks that reach the rectangle (frustum culling)
        if not chunks:
            return
        depth = self.occ.renderer.render_depth(K, cfw, w, h, only=chunks, znear=self.znear, zfar=self.zfar)
        vy, vx = np.nonzero(depth > 0)
        if len(vx) == 0:
            return
        z = depth[vy, vx].astype(np.float64)
        Xc = np.c_[(vx + 0.5 - K[0, 2]) / K[0, 0] * z, (vy + 0.5 - K[1, 2]) / K[1, 1] * z, z]
        f = self.maps.factor(rigid(Xc, invert(cfw)))
        if not np.any(f < 0.998):
            return
        full = np.ones((h, w, 3), np.float32)
        full[vy, vx] = f ** (1.0 / GAMMA)  # gamma on the coarse grid: the frame's values are gamma-encoded
        if self.warp is None:
            full = cv2.resize(full, (x1 - x0, y1 - y0), interpolation=cv2.INTER_LINEAR)
        else:
            warped = self._into_frame(full, hx0, hy0)
            if warped is None:
                return
            (x0, y0, x1, y1), full = warped
        rgb = frame.rgb.copy()
        rgb[y0:y1, x0:x1] = cv2.multiply(frame.rgb[y0:y1, x0:x1], full, dtype=cv2.CV_8U)
        frame.rgb = rgb
        self.darkened += 1

    def _into_frame(self, grid: np.ndarray, gx0: int, gy0: int):
        """The coarse canvas grid's factor (h, w, 3) (its pixel (0, 0) at grid pixel (gx0, gy0)) resampled into
        the distorted frame's pixels: (frame rectangle (x0, y0, x1, y1), (y1 - y0, x1 - x0, 3)), None if the
        grid falls outside the frame."""
        import cv2

        W, H = self.size  # the canvas
        m = self.warp.map  # (frame H, frame W, 2): canvas pixel of each frame pixel (centre 0)
        gx = (m[..., 0] + 0.5) * (self.half[0] / W) - 0.5 - gx0
        gy = (m[..., 1] + 0.5) * (self.half[1] / H) - 0.5 - gy0
        h, w = grid.shape[:2]
        inside = (gx > -1) & (gx < w) & (gy > -1) & (gy < h)
        rows, cols = np.nonzero(inside.any(1))[0], np.nonzero(inside.any(0))[0]
        if len(rows) == 0:
            return None
        y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        out = cv2.remap(
            grid,
            np.ascontiguousarray(gx[y0:y1, x0:x1], np.float32),
            np.ascontiguousarray(gy[y0:y1, x0:x1], np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,  # the grid's edge texels are 1 or the factor beside the edge
        )
        return (int(x0), int(y0), int(x1), int(y1)), out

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
        """Redraw, ambient-only, the objects' visible pixels in the real scene's shadow: one render of the
        rectangle where the shadowed surface samples fall on the mask (none when they fall nowhere on it)."""
        cfw = frame.cam_from_world
        W, H = self.size
        Xc = rigid(self.shadowed_samples, cfw)
        front = Xc[:, 2] > self.znear
        u = np.floor(Xc[front, 0] / Xc[front, 2] * self.K[0, 0] + self.K[0, 2]).astype(np.int64)
        v = np.floor(Xc[front, 1] / Xc[front, 2] * self.K[1, 1] + self.K[1, 2]).astype(np.int64)
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        u, v = u[inside], v[inside]
        seen = frame.mask[v, u] > 0
        if not seen.any():  # nothing to redraw: no render this frame
            return
        pad = SHADOW_PAD
        x0, y0 = max(int(u[seen].min()) - pad, 0), max(int(v[seen].min()) - pad, 0)
        x1, y1 = min(int(u[seen].max()) + pad + 1, W), min(int(v[seen].max()) + pad + 1, H)
        K = self.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        rgba, depth = self.occ.renderer.render_rgba(
            K, cfw, x1 - x0, y1 - y0, only=self.occ.names, lambert=self.ambient_only, znear=self.znear, zfar=self.zfar
        )
        box = (xs >= x0) & (xs < x1) & (ys >= y0) & (ys < y1)
        ly, lx = ys[box] - y0, xs[box] - x0
        full = (rgba[ly, lx, 3] == 255) & (depth[ly, lx] > 0)  # inside the objects (edges keep their blend)
        ly, lx = ly[full], lx[full]
        z = depth[ly, lx].astype(np.float64)
        pts = rigid(np.c_[(lx + 0.5 - K[0, 2]) / K[0, 0] * z, (ly + 0.5 - K[1, 2]) / K[1, 1] * z, z], invert(cfw))
        shadowed = self.maps.in_real_shadow(pts)
        ly, lx = ly[shadowed], lx[shadowed]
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


def _in_real_shadow(maps: ShadowMaps, objects: list, samples: int = 20000) -> np.ndarray:
    """(M, 3) world points, sampled on the objects' surfaces, that the scene keeps the key light from (the
    objects and the light are static: a frame needs the per-pixel test only where these are seen)."""
    import trimesh

    out = [np.zeros((0, 3))]
    if maps.key_view is None:
        return out[0]
    for o in objects:
        for g in o.scene.dump():
            if not isinstance(g, trimesh.Trimesh) or len(g.faces) == 0:
                continue
            pts, _ = trimesh.sample.sample_surface(g, samples, seed=0)
            pts = rigid(np.asarray(pts, np.float64), np.asarray(o.world_from_object, np.float64))
            out.append(pts[maps.in_real_shadow(pts)])
    return np.concatenate(out)
