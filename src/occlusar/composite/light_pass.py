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
        self.reach = _hull_vertices(self.maps.reach_points())  # their image's rectangle: the hull's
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
        return self._depth(view.K, view.cam_from_world, view.size, view.size, names, view.znear, view.zfar)

    def _depth(self, K, cfw, width: int, height: int, names: list[str], znear: float, zfar: float) -> np.ndarray:
        """Depth (height, width) of the named meshes, 0 where empty, read from the compositor's own colour
        pass: at the start its shader programs are compiled here instead of in the first frame's render
        (about 80 ms of llvmpipe's CPU, paid once either way)."""
        return self.occ.renderer.render_rgba(
            K, cfw, width, height, only=names, lambert=self.occ.lambert, znear=znear, zfar=zfar
        )[1]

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

    def _darken(self, frame: FrameState) -> None:
        """Darken the plate in frame.out (and frame.plain) where the shadows fall, outside the objects.

        Done on the composited frame rather than on the plate before compositing, so that the occlusion
        edges are found on the frame as decoded (`render.edge_refine` guides its matte by the plate: a
        darkened plate moved silhouette pixels far from any shadow). The objects' visible pixels (the mask)
        keep their colour; a pixel outside the mask that an object's edge covers partly is darkened
        whole (its coverage is under 1/2)."""
        cfw = frame.cam_from_world
        roi = self._roi(cfw)
        if roi is None:
            return
        grid = self._factor_grid(cfw, roi)
        if grid is None:
            return
        rect, fac = grid
        if frame.out is not None:
            keep = None if frame.mask is None else frame.mask[rect[1] : rect[3], rect[0] : rect[2]] > 0
            frame.out = _multiply(frame.out, frame.rgb, rect, fac, keep)
        if frame.plain is not None and frame.plain is not frame.out:
            x0, y0, x1, y1 = rect
            same = np.all(frame.plain[y0:y1, x0:x1] == frame.rgb[y0:y1, x0:x1], axis=-1)
            frame.plain = _multiply(frame.plain, frame.rgb, rect, fac, ~same)
        self.darkened += 1

    def _factor_grid(self, cfw: np.ndarray, roi):
        """The shadows' factor inside roi: (frame rectangle (x0, y0, x1, y1), (y1 - y0, x1 - x0, 3) uint8
        factor x 255, gamma-encoded), None where nothing darkens. Computed on a grid SHADOW_STEP x coarser
        on the scene mesh's depth there, resampled into the frame's pixels only over its darkened part."""
        import cv2

        W, H = self.size
        K = self.K.copy()
        K[0] *= self.half[0] / W
        K[1] *= self.half[1] / H  # COLMAP convention: scaling K scales the pixel grid, corner at the origin
        x0, y0, x1, y1 = roi
        hx0, hy0 = x0 * self.half[0] // W, y0 * self.half[1] // H
        hx1, hy1 = -(-x1 * self.half[0] // W), -(-y1 * self.half[1] // H)
        fx0, fy0 = hx0 * W // self.half[0], hy0 * H // self.half[1]  # the crop on the coarse grid, in frame pixels
        fx1, fy1 = min(-(-hx1 * W // self.half[0]), W), min(-(-hy1 * H // self.half[1]), H)
        w, h = hx1 - hx0, hy1 - hy0
        K[0, 2] -= hx0
        K[1, 2] -= hy0
        self.occ._set_scene_pose(np.eye(4))  # the depth-mask pass sets its own pose (its depth bias) per frame
        chunks = self.occ._chunks_in((fx0, fy0, fx1, fy1), cfw)  # the chunks that reach the rectangle
        if not chunks:
            return None
        # depth only: half the CPU of the colour pass's read-back at this size (1.4 against 3.1 ms)
        depth = self.occ.renderer.render_depth(K, cfw, w, h, only=chunks, znear=self.znear, zfar=self.zfar)
        dark = self.maps.darkening(depth, K, cfw)
        if not np.any(dark > 0.002):
            return None
        # gamma on the coarse grid: the frame's values are gamma-encoded
        fac = np.rint(255.0 * (1.0 - dark) ** (1.0 / GAMMA)).astype(np.uint8)
        if self.warp is not None:
            return self._into_frame(fac, hx0, hy0)
        # only the grid's darkened part (one texel around it, for the bilinear edge) is resampled
        rows, cols = np.nonzero((fac < 255).any(-1).any(1))[0], np.nonzero((fac < 255).any(-1).any(0))[0]
        if len(rows) == 0:
            return None
        gy0, gy1 = max(rows[0] - 1, 0), min(rows[-1] + 2, h)
        gx0, gx1 = max(cols[0] - 1, 0), min(cols[-1] + 2, w)
        sx, sy = self.half[0] / W, self.half[1] / H
        # frame pixel x (centre x + 0.5) sits at coarse x' = (x + 0.5) sx - 0.5 (coarse centres at integers)
        X0, X1 = max(int(np.floor((hx0 + gx0 + 0.5) / sx - 0.5)), 0), min(int(np.ceil((hx0 + gx1 - 0.5) / sx + 0.5)), W)
        Y0, Y1 = max(int(np.floor((hy0 + gy0 + 0.5) / sy - 0.5)), 0), min(int(np.ceil((hy0 + gy1 - 0.5) / sy + 0.5)), H)
        if X1 <= X0 or Y1 <= Y0:
            return None
        M = np.array([[sx, 0, (X0 + 0.5) * sx - 0.5 - hx0], [0, sy, (Y0 + 0.5) * sy - 0.5 - hy0]])
        out = cv2.warpAffine(
            fac,
            M,
            (X1 - X0, Y1 - Y0),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(255, 255, 255),
        )
        return (X0, Y0, X1, Y1), out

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
        """The objects' shadows on the plate (`_darken`), then the real scene's shadow on the objects: their
        visible pixels that the scene hides from the key light show their ambient-lit colour (an
        ambient-only render of the objects at this pose)."""
        if self.maps is None or frame.cam_from_world is None:
            return
        t0 = time.perf_counter()
        self.frames += 1
        self._darken(frame)
        if self.real_shadow_on_objects and frame.mask is not None:
            self._shade_objects(frame)
        self.seconds += time.perf_counter() - t0

    def _shade_objects(self, frame: FrameState) -> None:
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
        ly, lx = np.nonzero(frame.mask[y0:y1, x0:x1])  # the visible object pixels there
        full = (rgba[ly, lx, 3] == 255) & (depth[ly, lx] > 0)  # inside the objects (edges keep their blend)
        ly, lx = ly[full], lx[full]
        z = depth[ly, lx].astype(np.float64)
        pts = rigid(np.c_[(lx + 0.5 - K[0, 2]) / K[0, 0] * z, (ly + 0.5 - K[1, 2]) / K[1, 1] * z, z], invert(cfw))
        shadowed = self.maps.in_real_shadow(pts)
        ly, lx = ly[shadowed], lx[shadowed]
        if len(lx):
            out = frame.out if frame.out is not frame.rgb else frame.out.copy()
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


def _hull_vertices(P: np.ndarray) -> np.ndarray:
    """The vertices (M, 3) of the convex hull of points P (N, 3): in front of a camera when they all are, and
    their image's bounding rectangle is the points' (a perspective image of a convex set is convex)."""
    if len(P) < 8:
        return P
    from scipy.spatial import ConvexHull, QhullError

    try:  # joggled: points on one plane (a floor) give a hull too, of input points
        return P[ConvexHull(P, qhull_options="QJ").vertices]
    except QhullError:
        return P


def _multiply(img: np.ndarray, plate: np.ndarray, rect, fac: np.ndarray, keep: np.ndarray | None) -> np.ndarray:
    """img (H, W, 3) uint8 times fac (h, w, 3) uint8 / 255 inside rect, except where keep (h, w) is True;
    a copy when img is the plate itself (the decoded frame is not changed), else in place."""
    import cv2

    out = img.copy() if img is plate else img
    x0, y0, x1, y1 = rect
    if keep is not None and keep.any():
        fac = fac.copy()
        fac[keep] = 255
    region = out[y0:y1, x0:x1]
    cv2.multiply(region, fac, dst=region, scale=1 / 255.0)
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
