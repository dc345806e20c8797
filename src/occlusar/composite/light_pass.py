"""The light of the composite: the objects shaded by the scene's light, their shadows on the real scene.

`resolve_light(spec, light_dir, ws_root)` turns `--light auto|headlight|FILE` and `--light-dir x,y,z` into
a SceneLight (None: the fixed headlight); `LightPass` is the per-frame pass (`composite.passes`): at the
start it gives the run's renderer the light (`light.shading.ShaderLight`) and computes the shadow maps
(`composite.shadows`); per frame it renders the scene's depth where the shadows can fall (`render`, on the
GL thread) and, once the frame is composited, darkens the plate there (`after`, on the finisher thread).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry import invert
from ..light.model import GAMMA, KeyLight, SceneLight, headlight, luminance, parse_direction, read_light
from ..light.shading import ShaderLight
from .passes import FramePass, FrameState, PassRun
from .shadows import ShadowMaps, render_maps, rigid

log = logging.getLogger(__name__)

LIGHT_FILE = "light.json"
SHADOW_STEP = 3
"""The shadows are computed on a grid this many times coarser than the frame (they are soft), then resized."""
SHADOW_PAD = 8
"""Pixels added around the shadowed samples' image when the objects' shadowed part is redrawn."""
SHADOW_GAP = 4 * SHADOW_STEP
"""The shadows' rectangles of a frame nearer to one another than this many pixels are drawn as one (their
coarse grids, resampled with a texel around what darkens, then never overlap)."""
MERGE_PX = 9000
"""Two of a frame's shadow rectangles are drawn as one where that adds at most this many pixels: a draw's own
cost (its clear, read-back and state, ~0.1 ms) is about that of 1,000 texels of the coarse grid."""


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


def prepared_shadings(spec: str, light_dir: str | None, ws_root: Path | None, shadows: bool) -> tuple:
    """The shadings `LightPass.start` gives the run's renderer (the light's `ShaderLight` and, with a key
    light's shadows, the objects' ambient-only one), for `view.gl.prepare` to make their programs before
    the run; () for the headlight or a light that does not resolve (the pass reports that at its start)."""
    try:
        light, _ = resolve_light(spec, light_dir, ws_root)
    except InputError:
        return ()
    from ..view.gl import warm_up_factor_maps

    # the shadows' factor program: the contact shadow's alone without a key light (the maps have no key map)
    factor = (warm_up_factor_maps(key=bool(light is not None and light.keys)),) if shadows else ()
    if light is None:
        return factor
    if not (shadows and light.keys):  # no key light: nothing in the real scene's shadow to redraw
        return (ShaderLight(light),) + factor
    return (ShaderLight(light), ShaderLight(replace(light, keys=()))) + factor


class LightPass(FramePass):
    """Shading by `light` (None: keep the headlight) and, with `shadows`, the shadows on the plate."""

    name = "light"
    pipelined = True  # `render` draws what a frame needs, `after` only computes on it (`composite.passes`)

    def __init__(self, light: SceneLight | None, source: str, shadows: bool = True):
        self.light, self.source, self.shadows = light, source, shadows
        self.maps = None
        self.frames = self.darkened = self.objects_shadowed = 0
        self.seconds = 0.0  # the start's and `render`'s (GL thread)
        self.after_seconds = 0.0  # `after`'s (the finisher thread)
        self._renders: dict[int, _FrameRenders] = {}  # frame index -> what `render` drew for `after`
        self._built = None  # the maps being made (`start`), a Future
        self._factor_maps = None  # the maps as the renderer's `render_factor` takes them (None: on the CPU)
        self._pool = None  # the maps' thread, kept for the poses' projections (`before`)
        self._ahead: dict = {}  # frame index -> Future of `_pose_work`'s (rectangle, samples' pixels)
        self._early = None  # the maps made before the run's renderer is (`early`), a Future

    def early(self, objects: list, occluder, own_renderer: bool) -> None:
        """The shadow maps made from the inputs alone while the run's renderer is still being made
        (`view.gl.prepare`: the frame loop's thread waits for it, about a quarter of a second on 2 cores):
        their depth renders by that renderer itself, in its thread, once made (`view.gl.on_prepared`: its
        programs, the same depths as `start`'s renders; a GL context of the maps' own, made and drawn in for
        the first time, its draws' code generated again, cost ~0.15 CPU s more a run), then `_build` in the
        maps' thread, beside the renderer's warm-up.
        Only where the run draws array objects with the renderer `prepare` makes (elsewhere, and where a
        job comes too late for it, `start` renders them with the run's renderer); the contact shadow alone
        (the headlight) too: its two maps."""
        arrays = all(getattr(o, "primitives", None) is not None for o in objects)
        if not (self.shadows and own_renderer and arrays and occluder is not None and objects):
            return
        from concurrent.futures import Future, ThreadPoolExecutor

        from ..view.gl import on_prepared

        renders: Future = Future()
        objects = list(objects)

        def job(renderer) -> None:  # in the renderer's thread; None: no renderer, `start` renders them
            try:
                renders.set_result(None if renderer is None else self._renders_on(renderer, objects, occluder))
            except Exception as e:  # a driver error: the run's renderer draws them at the start instead
                log.debug("shadow maps: not rendered before the run (%s)", e)
                renders.set_result(None)

        if not on_prepared(job):
            return
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="shadow-maps")
        self._early = self._pool.submit(self._early_maps, renders, objects)

    def _early_maps(self, renders, objects: list) -> tuple | None:
        """`_build` on the maps' renders made before the run (`early`), once they are; None where they could
        not be made (`start` then renders them with the run's renderer)."""
        renders = renders.result()
        return None if renders is None else self._build(renders, objects)

    def _renders_on(self, r, objects: list, occluder):
        """The maps' depth renders by renderer `r` (an `view.gl.ArrayRenderer`, its context current), the
        objects and the scene added under names of their own and removed after."""
        names = [f"shadow-maps:object:{i}" for i in range(len(objects))]
        try:
            for name, o in zip(names, objects):
                r.add_primitives(name, o.primitives, pose=o.world_from_object)
            # one mesh: a depth render is the nearest surface, in any order (the run's chunks give the same)
            r.add_depth_mask("shadow-maps:scene", occluder)
            return self._render_maps(
                lambda view, only: r.render_depth(
                    view.K,
                    view.cam_from_world,
                    view.size,
                    view.size,
                    only=only,
                    znear=view.znear,
                    zfar=view.zfar,
                    culled=False,
                ),
                names,
                ["shadow-maps:scene"],
                [o.hull_world() for o in objects],
                occluder,
            )
        finally:
            for name in names + ["shadow-maps:scene"]:
                r.remove_mesh(name)

    def _render_maps(self, render_depth, objects: list[str], scene: list[str], hulls: list, occluder):
        """`render_maps` of this light for the objects (renderer names, hulls (M, 3) each) and scene."""
        bounds = np.asarray(occluder.bounds)
        return render_maps(
            render_depth,
            objects,
            scene,
            np.concatenate(hulls),
            self.light or headlight(),
            float(np.linalg.norm(bounds[1] - bounds[0])),
        )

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
        self.half = (max(width // SHADOW_STEP, 1), max(height // SHADOW_STEP, 1))
        self.chunks = [n for n, _ in occ.scene_chunks]
        # per frame the surface points come from depth renders of the run's renderer on a coarse grid (no
        # ray-casting scene: its BVH, and Open3D's import where nothing else needs it, cost seconds a run)
        self.K = np.asarray(run.K if self.warp is None else self.warp.canvas_K, np.float64)
        self.size = (width, height)
        self._objects, self._occluder = run.objects, run.occluder  # for `_wait`'s renders, if the early ones fail
        if self._early is not None:  # made, or being made, from the inputs (`early`)
            self._built, self._early = self._early, None
            self.seconds += time.perf_counter() - t0
            return
        renders = self._renders_here()
        # the renders here (the renderer's thread); what is computed on them in a thread of its own, while the
        # frame loop starts: the first frames' `render` waits for it (the frame loop holds them meanwhile when
        # it can, `ready`)
        from concurrent.futures import ThreadPoolExecutor

        self._pool = self._pool or ThreadPoolExecutor(1, thread_name_prefix="shadow-maps")
        self._built = self._pool.submit(self._build, renders, run.objects)
        self.seconds += time.perf_counter() - t0

    def _renders_here(self):
        """The maps' renders by the run's renderer (its thread)."""
        return self._render_maps(self._map_depth, self.occ.names, self.chunks, self.occ.object_hulls, self._occluder)

    def before(self, frame: FrameState) -> None:
        """Once the maps are made: the pose's projections that `render` needs (`_pose_work`) computed on the
        maps' thread while the GL thread renders the frame's objects (numpy on a few thousand points, ~0.6
        ms a frame the GL thread, the loop's busiest, no longer spends)."""
        if self._pool is None or frame.cam_from_world is None or not self.ready() or not self._wait():
            return
        self._ahead[frame.i] = self._pool.submit(self._pose_work, frame.cam_from_world)

    def _pose_work(self, cfw: np.ndarray) -> tuple:
        """(`_roi`, `_samples_px` or None) of a pose: what `render` computes first, without the GL."""
        return self._roi(cfw), self._samples_px(cfw) if self.real_shadow_on_objects else None

    def outputs(self):
        import contextlib

        @contextlib.contextmanager
        def pool_closed():  # the maps' thread ends with the run, failed or not
            try:
                yield
            finally:
                if self._pool is not None:
                    self._pool.shutdown(wait=False)
                    self._pool = None

        return pool_closed()

    def _build(self, renders, objects) -> tuple:
        """The maps from their renders, the points where they darken, the objects' samples in the real
        scene's shadow (`_wait` sets them as the pass's attributes). Needs nothing of the run's renderer."""
        maps = ShadowMaps(renders)
        # each group's image's rectangle is one of the frame's regions (`_roi`): that of the group's convex
        # hull, the points themselves standing for it (a perspective image of a convex set is convex, its
        # extremes at the hull's vertices; a few thousand points project in about 0.1 ms a frame, and SciPy's
        # Qhull, whose import cost the first frame ~0.2 CPU s, is not needed)
        reach = maps.reach_groups()
        # points of the objects' surfaces the real scene keeps the key light from (static: objects and light
        # do not move); a frame redraws only where these are seen
        samples = _in_real_shadow(maps, objects) if self.light is not None else np.zeros((0, 3))
        return maps, reach, samples

    def ready(self) -> bool:
        return self._built is None or self._built.done()

    def _wait(self) -> bool:
        """Whether the pass draws shadows, once the maps are made (errors from their thread raised here)."""
        if self._built is not None:
            built = self._built.result()
            if built is None:  # the early renders could not be made: the run's renderer draws them now
                built = self._build(self._renders_here(), self._objects)
            self.maps, self.reach, self.shadowed_samples = built
            on_objects = len(self.shadowed_samples) > 0
            if on_objects and self.warp is not None:
                log.warning(
                    "the real scene's shadow on the virtual objects is drawn for pinhole cameras only (this video "
                    "has lens distortion): the objects stay lit there"
                )
                on_objects = False
            self.real_shadow_on_objects = on_objects
            self._set_reach(self.reach)
            self._sample_columns = [np.ascontiguousarray(self.shadowed_samples[:, k], np.float64) for k in range(3)]
            self._factor_maps = _factor_maps(self.maps, self.occ.renderer)
            self._built = None  # last: a thread that finds it None finds everything above set
        return self.maps is not None

    def _map_depth(self, view, names) -> np.ndarray:
        self.occ._set_scene_pose(np.eye(4))  # the depth-mask pass scales it per frame (its depth bias)
        return self._depth(view.K, view.cam_from_world, view.size, view.size, names, view.znear, view.zfar)

    def _depth(self, K, cfw, width: int, height: int, names: list[str], znear: float, zfar: float) -> np.ndarray:
        """Depth (height, width) of the named meshes, 0 where empty, of the faces the compositor's colour
        pass draws (a depth mask's both sides). The array renderer draws it with its depth-only program (made
        before the run, in the renderer's prepare thread): at 256 x 256 a quarter to a half of the CPU of the
        colour pass's render with its depth alone read back, whose shader shades every texel; pyrender's
        colour pass reads both."""
        from ..view.gl import ArrayRenderer

        r = self.occ.renderer
        if isinstance(r, ArrayRenderer):
            return r.render_depth(K, cfw, width, height, only=names, znear=znear, zfar=zfar, culled=False)
        return r.render_rgba(K, cfw, width, height, only=names, lambert=self.occ.lambert, znear=znear, zfar=zfar)[1]

    def _set_reach(self, groups: list[np.ndarray]) -> None:
        """The reach groups (`ShadowMaps.reach_groups`) as `_roi` takes them: their points one after another,
        column by column, and where each group starts."""
        reach = np.concatenate(groups) if groups else np.zeros((0, 3))
        self._reach_columns = [np.ascontiguousarray(reach[:, k], np.float64) for k in range(3)]
        self._reach_starts = np.cumsum([0] + [len(g) for g in groups[:-1]]).astype(np.intp)

    def _roi(self, cfw: np.ndarray):
        """The image rectangles [(x0, y0, x1, y1), ...] the shadows can reach at this pose, one per group of
        the maps' texels that darken (`ShadowMaps.reach_groups`), those near one another drawn as one
        (`_merged`); None if none is in the frame."""
        w, h = self.size
        if len(self._reach_columns[0]) == 0:
            return None
        # `rigid`'s arithmetic on the points' coordinate columns (contiguous: a few thousand points), and the
        # extremes of x / z and y / z before the intrinsics (monotonic: the same extremes as of the pixels),
        # each group's by one reduction over all of them
        X, R, t = self._reach_columns, cfw[:3, :3], cfw[:3, 3]
        x, y, z = (X[0] * R[k, 0] + X[1] * R[k, 1] + X[2] * R[k, 2] + t[k] for k in range(3))
        at = self._reach_starts
        front = np.maximum.reduceat(z, at) > 0  # groups wholly behind the camera are left out
        if not front.any():
            return None
        if np.any(np.minimum.reduceat(z, at)[front] <= 1e-6):  # a group around the camera: the whole frame
            return [(0, 0, w, h)]
        with np.errstate(divide="ignore", invalid="ignore"):  # (the groups behind: not used)
            u, v = x / z, y / z
        f, c = self.K[[0, 1], [0, 1]], self.K[[0, 1], [2, 2]]
        lo = np.floor(np.c_[np.minimum.reduceat(u, at), np.minimum.reduceat(v, at)][front] * f + c)
        hi = np.ceil(np.c_[np.maximum.reduceat(u, at), np.maximum.reduceat(v, at)][front] * f + c)
        lo = np.maximum(lo.astype(int) - 2, 0)
        hi = np.minimum(hi.astype(int) + 2, (w, h))
        rects = [(int(a), int(b), int(c), int(d)) for (a, b), (c, d) in zip(lo, hi) if c > a and d > b]
        if not rects:
            return None
        # with lens distortion one rectangle: each grid is resampled into the frame with its edge replicated
        return _merged(rects, single=self.warp is not None)

    def _darken(self, frame: FrameState, grid_depth) -> None:
        """Darken the plate in frame.out (and frame.plain) where the shadows fall, outside the objects.

        Done on the composited frame rather than on the plate before compositing, so that the occlusion
        edges are found on the frame as decoded (`render.edge_refine` guides its matte by the plate: a
        darkened plate moved silhouette pixels far from any shadow). The objects' visible pixels (the mask)
        keep their colour, and so do the half-covered pixels the mask's tie rule left out (`_covered`); a
        pixel an object's edge covers less than half is darkened whole. `grid_depth`: `_grid_depth`'s
        renders of this pose (one per rectangle, `_roi`: they darken pixels apart)."""
        darkened = False
        for one in grid_depth or ():
            grid = self._factor_grid(frame.cam_from_world, one)
            if grid is None:
                continue
            rect, fac = grid
            if frame.out is not None:
                frame.out = _multiply(frame.out, frame.rgb, rect, fac, _covered_in(frame, rect))
            if frame.plain is not None and frame.plain is not frame.out:
                x0, y0, x1, y1 = rect
                same = np.all(frame.plain[y0:y1, x0:x1] == frame.rgb[y0:y1, x0:x1], axis=-1)
                frame.plain = _multiply(frame.plain, frame.rgb, rect, fac, ~same)
            darkened = True
        self.darkened += darkened

    def _grid_depth(self, cfw: np.ndarray, roi=False):
        """`_grid_rect`'s renders of the rectangles the shadows can reach at this pose (a list), None where
        they cannot reach the frame. `roi`: `_roi(cfw)` if known."""
        roi = self._roi(cfw) if roi is False else roi
        if roi is None:
            return None
        out = [g for g in (self._grid_rect(cfw, rect) for rect in roi) if g is not None]
        return out or None

    def _grid_rect(self, cfw: np.ndarray, roi: tuple):
        """The scene mesh's depth on the coarse grid (SHADOW_STEP x coarser than the frame) over a rectangle
        the shadows can reach at this pose (the GL part of the darkening): (K of the crop, its corner (hx0,
        hy0) on the grid, depth (h, w) float32 (0 = none) or None, factor (h, w, C) uint8 or None), None where
        no scene chunk reaches it. With the array renderer the GPU draws the factor itself from the maps
        (`view.gl.ArrayRenderer.render_factor`; the depth is None), else the depth is read back and
        `_factor_grid` computes the factor (`ShadowMaps.darkening`)."""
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
        r = self.occ.renderer
        if self._factor_maps is not None:  # the factor itself, drawn by the GPU from the maps (`_factor_grid`)
            grey = self.maps.key_tex is None
            fac = r.render_factor(K, cfw, w, h, chunks, self._factor_maps, self.znear, self.zfar, grey=grey)
            return K, hx0, hy0, None, fac
        # depth only: half the CPU of the colour pass's read-back at this size (1.4 against 3.1 ms)
        depth = r.render_depth(K, cfw, w, h, only=chunks, znear=self.znear, zfar=self.zfar)
        return K, hx0, hy0, depth, None

    def _factor_grid(self, cfw: np.ndarray, grid_depth):
        """The shadows' factor where `_grid_depth`'s render (`grid_depth`) sees them: (frame rectangle (x0,
        y0, x1, y1), (y1 - y0, x1 - x0, 3) uint8 factor x 255, gamma-encoded), None where nothing darkens.
        Computed on the coarse grid, resampled into the frame's pixels only over its darkened part."""
        import cv2

        W, H = self.size
        K, hx0, hy0, depth, fac = grid_depth
        # (h, w, 3), or (h, w, 1) without a key light: the contact shadow is grey, its channels equal, and
        # everything below is per channel (the bilinear resampling of uint8 in integer arithmetic): one
        # channel is computed and copied into three at the end
        if fac is None:
            fac = self._cpu_factor(depth, K, cfw)
        elif self.warp is not None and not np.any(fac < 255):  # (without a lens: found below)
            fac = None
        if fac is None:
            return None
        h, w = fac.shape[:2]
        if self.warp is not None:
            return self._into_frame(np.repeat(fac, 3, axis=2) if fac.shape[2] == 1 else fac, hx0, hy0)
        # only the grid's darkened part (one texel around it, for the bilinear edge) is resampled
        lt = fac < 255  # (any over the 3 channels last: numpy reduces a short inner axis slowly)
        rows, cols = np.nonzero(lt.reshape(h, -1).any(1))[0], np.nonzero(lt.any(0).any(-1))[0]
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
        if out.ndim == 2:  # one channel resampled (OpenCV drops its axis): the grey factor in three
            out = cv2.merge([out, out, out])
        return (X0, Y0, X1, Y1), out

    def _cpu_factor(self, depth: np.ndarray, K: np.ndarray, cfw: np.ndarray) -> np.ndarray | None:
        """`_factor_grid`'s factor (h, w, C) uint8 of a grid depth render (h, w) computed here (a renderer
        without `render_factor`); None where nothing darkens."""
        dark = self.maps.darkening(depth, K, cfw, grey=True)
        if not np.any(dark > 0.002):
            return None
        # gamma on the coarse grid (the frame's values are gamma-encoded), over the texels that darken by more
        # than 1e-3 (less gives 255 x 0.99955 = 254.88 or more: 255 once rounded)
        fac = np.full(dark.shape, 255, np.uint8)
        # the largest channel by two maximums: numpy's any() over the short last axis costs ten times more
        some = (
            dark[..., 0] if dark.shape[2] == 1 else np.maximum(np.maximum(dark[..., 0], dark[..., 1]), dark[..., 2])
        ) > 1e-3
        r, c = np.nonzero(some.any(1))[0], np.nonzero(some.any(0))[0]
        sub = (slice(r[0], r[-1] + 1), slice(c[0], c[-1] + 1))
        d, f = dark[sub], fac[sub]
        big = d > 1e-3  # the values the gamma takes below 255, the others stay 255
        f[big] = np.rint(255.0 * (1.0 - d[big]) ** (1.0 / GAMMA)).astype(np.uint8)
        return fac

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

    def render(self, frame: FrameState) -> None:
        """What `after` needs drawn at this pose: the scene's depth on the shadows' grid and, where the real
        scene shadows the objects, their ambient-only render (`_FrameRenders`)."""
        if frame.cam_from_world is None or not self._wait():
            return
        t0 = time.perf_counter()
        cfw = frame.cam_from_world
        ahead = self._ahead.pop(frame.i, None)  # `before`'s projections (none for the frames held meanwhile)
        roi, px = ahead.result() if ahead is not None else (False, None)
        shade = seen = None
        if self.real_shadow_on_objects and frame.rendered is not None and frame.rendered.patches:
            # the mask, known only once blended, lies where the objects are drawn without the scene: drawn
            # around the samples there, the rectangle holds the one `after` cuts out around those on the mask
            px = self._samples_px(cfw) if px is None else px  # for `after` too (the same pose)
            # which samples fall there: on the maps' thread while this one draws the factor (each render reads
            # back only what it drew: their order changes no pixel)
            seen = (
                _done(_seen_on, frame.rendered, px)
                if self._pool is None
                else self._pool.submit(_seen_on, frame.rendered, px)
            )
        else:
            px = None
        grid = self._grid_depth(cfw, roi)
        if seen is not None:
            shade = self._ambient_render(cfw, None, px=px, seen=seen.result())
        self._renders[frame.i] = _FrameRenders(grid, shade, px=px)
        self.seconds += time.perf_counter() - t0

    def after(self, frame: FrameState) -> None:
        """The objects' shadows on the plate (`_darken`), then the real scene's shadow on the objects: their
        visible pixels that the scene hides from the key light show their ambient-lit colour (an
        ambient-only render of the objects at this pose). Draws nothing when `render` ran for the frame (the
        frame loop); else (a single image) it renders here."""
        if frame.cam_from_world is None or not self._wait():
            return
        drawn = self._renders.pop(frame.i, None)
        t0 = time.perf_counter()
        if drawn is None:
            drawn = _FrameRenders(self._grid_depth(frame.cam_from_world), None, inline=True)
        self.frames += 1
        self._darken(frame, drawn.grid_depth)
        if self.real_shadow_on_objects and frame.mask is not None and (drawn.inline or drawn.shade is not None):
            self._shade_objects(frame, drawn, _covered(frame))  # (nothing to redraw without its render)
        self.after_seconds += time.perf_counter() - t0

    def _samples_px(self, cfw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (u, v) (int64 (M,) each) of the samples in the real scene's shadow inside the frame."""
        W, H = self.size
        X, R, t = self._sample_columns, cfw[:3, :3], cfw[:3, 3]  # `rigid`'s arithmetic, column by column
        x, y, z = (X[0] * R[k, 0] + X[1] * R[k, 1] + X[2] * R[k, 2] + t[k] for k in range(3))
        front = z > self.znear
        x, y, z = x[front], y[front], z[front]
        u = np.floor(x / z * self.K[0, 0] + self.K[0, 2]).astype(np.int64)
        v = np.floor(y / z * self.K[1, 1] + self.K[1, 2]).astype(np.int64)
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        return u[inside], v[inside]

    def _rect(self, u: np.ndarray, v: np.ndarray) -> tuple[int, int, int, int]:
        """The rectangle (x0, y0, x1, y1) around pixels (u, v) (non-empty), SHADOW_PAD wider, in the frame."""
        W, H = self.size
        pad = SHADOW_PAD
        x0, y0 = max(int(u.min()) - pad, 0), max(int(v.min()) - pad, 0)
        x1, y1 = min(int(u.max()) + pad + 1, W), min(int(v.max()) + pad + 1, H)
        return x0, y0, x1, y1

    def _ambient_render(self, cfw: np.ndarray, drawn: list | None, mask: np.ndarray | None = None, px=None, seen=None):
        """The objects' ambient-only render (rectangle, rgba (h, w, 4), depth (h, w)) around the shadowed
        samples that fall on `drawn` ((roi, (h, w) bool) pairs: where the objects are drawn, a superset of
        the mask) or, given `mask`, on the mask; None when none does. `px`: `_samples_px(cfw)` if known;
        `seen`: which of them fall there (`_seen_on`), if known."""
        u, v = self._samples_px(cfw) if px is None else px
        if seen is None:
            seen = mask[v, u] > 0 if mask is not None else _seen_in(drawn, u, v)
        if not seen.any():  # nothing to redraw: no render this frame
            return None
        x0, y0, x1, y1 = rect = self._rect(u[seen], v[seen])
        K = self.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        rgba, depth = self.occ.renderer.render_rgba(
            K, cfw, x1 - x0, y1 - y0, only=self.occ.names, lambert=self.ambient_only, znear=self.znear, zfar=self.zfar
        )
        return rect, rgba, depth

    def _shade_objects(self, frame: FrameState, drawn: _FrameRenders, covered: np.ndarray) -> None:
        """Redraw, ambient-only, the objects' visible pixels in the real scene's shadow: inside the rectangle
        around the shadowed surface samples that fall on `covered` (`_covered`: nothing when they fall
        nowhere on it), from the render `render` made (a rectangle that holds this one) or, without it, one
        made here."""
        cfw = frame.cam_from_world
        if drawn.inline:
            drawn.shade = self._ambient_render(cfw, None, covered)
        if drawn.shade is None:
            return
        u, v = self._samples_px(cfw) if drawn.px is None else drawn.px
        seen = covered[v, u] > 0
        if not seen.any():
            return
        x0, y0, x1, y1 = self._rect(u[seen], v[seen])
        (bx0, by0, _, _), rgba, depth = drawn.shade
        crop = (slice(y0 - by0, y1 - by0), slice(x0 - bx0, x1 - bx0))
        rgba, depth = rgba[crop], depth[crop]
        K = self.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        ly, lx = np.nonzero(covered[y0:y1, x0:x1])  # the visible object pixels there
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
        self._wait()
        out = {
            "source": self.source,
            "key": None,
            "shadows": self.maps is not None,
            "frames_darkened": self.darkened,
            "frames_objects_in_real_shadow": self.objects_shadowed,
            "seconds": round(self.seconds + self.after_seconds, 3),
            "after_seconds": round(self.after_seconds, 3),  # of them on the finisher thread
        }
        if self.light is not None and self.light.keys:
            k = self.light.keys[0]
            out["key"] = {
                "kind": k.kind,
                "direction": np.round(k.direction, 4).tolist(),
                "relative_to_ambient": k.relative_to_ambient,
            }
        return out


@dataclass
class _FrameRenders:
    """What `LightPass.render` drew of one frame for its `after`: `_grid_depth`'s result and the objects'
    ambient-only render (`_ambient_render`'s) or None; `inline`: none made beforehand, `after` renders."""

    grid_depth: list | None
    shade: tuple | None
    inline: bool = False
    px: tuple | None = None
    """`LightPass._samples_px` of the frame's pose when `render` computed it, for `after`."""


def _merged(rects: list, single: bool = False) -> list:
    """Rectangles (x0, y0, x1, y1) with those nearer than SHADOW_GAP to one another, or whose bounding
    rectangle adds at most MERGE_PX pixels to theirs, replaced by that (all of them by one with `single`)."""
    rects = [tuple(r) for r in rects]
    while len(rects) > 1:
        pairs = ((i, j) for i in range(len(rects)) for j in range(i + 1, len(rects)))
        for i, j in pairs:
            a, b = rects[i], rects[j]
            u = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
            g = SHADOW_GAP
            near = a[0] - g < b[2] and b[0] - g < a[2] and a[1] - g < b[3] and b[1] - g < a[3]
            if single or near or _area(u) <= _area(a) + _area(b) + MERGE_PX:
                rects = [r for k, r in enumerate(rects) if k not in (i, j)] + [u]
                break
        else:
            break
    return rects


def _area(r) -> int:
    return (r[2] - r[0]) * (r[3] - r[1])


def _seen_in(drawn: list, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(M,) bool: the pixels (u, v) (M,) each that fall on `drawn` ((roi, (h, w) bool) pairs)."""
    seen = np.zeros(len(u), bool)
    for (x0, y0, x1, y1), where in drawn:
        inside = (u >= x0) & (u < x1) & (v >= y0) & (v < y1)
        seen[inside] |= where[v[inside] - y0, u[inside] - x0]
    return seen


def _seen_on(rendered, px: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """`_seen_in` of where a frame's renders (`composite.frames.Rendered`) draw the objects."""
    return _seen_in(rendered.drawn(), *px)


def _done(f, *args):
    """f(*args) as a finished Future."""
    from concurrent.futures import Future

    out = Future()
    out.set_result(f(*args))
    return out


def _factor_maps(maps: ShadowMaps | None, renderer):
    """`maps` for `view.gl.ArrayRenderer.render_factor` (the darkening drawn by the GPU), None for a renderer
    without it (pyrender's: the factor is computed from a depth render, `ShadowMaps.darkening`)."""
    from ..view.gl import ArrayRenderer, FactorMaps

    if maps is None or not isinstance(renderer, ArrayRenderer):
        return None
    key = maps.key_view
    return FactorMaps(
        maps.contact_tex,
        maps.contact_view.K,
        maps.contact_view.cam_from_world,
        maps.key_tex,
        None if key is None else key.K,
        None if key is None else key.cam_from_world,
        float(maps.object_size),
        GAMMA,
    )


def _covered(frame: FrameState) -> np.ndarray | None:
    """(H, W) uint8, nonzero where the objects cover at least half of a pixel: the mask, plus the pixels at
    exactly half that its tie rule left out of the matte (`Rendered.half_lost`); None without a mask. The
    matte follows the truth's split of such pixels; the colours (a shadow kept off them, their shading)
    follow the coverage, as they did before the tie rule."""
    lost = getattr(frame.rendered, "half_lost", None)
    if frame.mask is None or lost is None:
        return frame.mask
    covered = frame.mask.copy()
    covered[lost] = 255
    return covered


def _covered_in(frame: FrameState, rect) -> np.ndarray | None:
    """`_covered(frame)`'s rectangle (x0, y0, x1, y1) as (h, w) bool, without copying the whole mask."""
    if frame.mask is None:
        return None
    x0, y0, x1, y1 = rect
    covered = frame.mask[y0:y1, x0:x1] > 0
    lost = getattr(frame.rendered, "half_lost", None)
    if lost is not None:
        ys, xs = lost
        inside = (ys >= y0) & (ys < y1) & (xs >= x0) & (xs < x1)
        covered[ys[inside] - y0, xs[inside] - x0] = True
    return covered


def _multiply(img: np.ndarray, plate: np.ndarray, rect, fac: np.ndarray, keep: np.ndarray | None) -> np.ndarray:
    """img (H, W, 3) uint8 times fac (h, w, 3) uint8 / 255 inside rect, except where keep (h, w) is True;
    a copy when img is the plate itself (the decoded frame is not changed), else in place."""
    import cv2

    out = img.copy() if img is plate else img
    x0, y0, x1, y1 = rect
    if keep is not None and keep.any():
        fac = fac.copy()  # 255 where kept (OpenCV's masked set: a tenth of numpy's boolean assignment)
        cv2.bitwise_or(fac, (255, 255, 255, 0), dst=fac, mask=np.ascontiguousarray(keep).view(np.uint8))
    region = out[y0:y1, x0:x1]
    cv2.multiply(region, fac, dst=region, scale=1 / 255.0)
    return out


def _in_real_shadow(maps: ShadowMaps, objects: list, samples: int = 20000) -> np.ndarray:
    """(M, 3) world points, sampled on the objects' surfaces, that the scene keeps the key light from (the
    objects and the light are static: a frame needs the per-pixel test only where these are seen)."""
    out = [np.zeros((0, 3))]
    if maps.key_view is None:
        return out[0]
    for o in objects:
        for tri in _object_triangles(o):
            pts = _surface_samples(tri, samples, seed=0)
            pts = rigid(pts, np.asarray(o.world_from_object, np.float64))
            out.append(pts[maps.in_real_shadow(pts)])
    return np.concatenate(out)


def _object_triangles(o) -> list[np.ndarray]:
    """The triangles (F, 3, 3) float64 (object frame, the file's face order) of each mesh of a virtual object
    with faces: an array object's from its float64 vertices (`_array_triangles`) or, failing that, read
    again from its plain OBJ (`render.obj_arrays`); else its trimesh.Scene's geometries."""
    if getattr(o, "primitives", None) is not None:
        tri = _array_triangles(o)
        if tri is not None:
            return [tri]
    if getattr(o, "primitives", None) is not None and getattr(o, "path", None) is not None:
        from ..render.obj_arrays import read_plain_obj

        plain = read_plain_obj(o.path)
        if plain is not None:
            v, f, _ = plain
            return [v[f]] if len(f) else []
    import trimesh

    return [
        np.asarray(g.vertices, np.float64)[np.asarray(g.faces)]
        for g in o.scene.dump()
        if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0
    ]


def _array_triangles(o) -> np.ndarray | None:
    """An array object's triangles (F, 3, 3) float64, the file's own values in its face order, without
    reading the file again (its pure-Python parse cost ~8 ms for a 642-vertex sphere): the one primitive's
    corners (float32, face order) matched to the object's float64 vertices (`vertices`, those the faces use)
    by their float32 values. None where that is not one to one (two vertices of one float32 value) or the
    object is not one primitive of corners."""
    v, prims = getattr(o, "vertices", None), o.primitives
    if v is None or len(prims) != 1 or prims[0].indices is not None:
        return None
    pos = np.ascontiguousarray(prims[0].positions, np.float32)
    if pos.ndim != 2 or pos.shape[1] != 3 or len(pos) % 3 or len(v) == 0:
        return None
    v = np.asarray(v, np.float64)
    as_bytes = np.dtype((np.void, 12))  # a float32 triple's bits: equal exactly when the values are
    keys = np.ascontiguousarray(v.astype(np.float32)).view(as_bytes).ravel()
    order = np.argsort(keys, kind="stable")
    ranked = keys[order]
    if np.any(ranked[1:] == ranked[:-1]):
        return None
    corners = pos.view(as_bytes).ravel()
    at = np.minimum(np.searchsorted(ranked, corners), len(ranked) - 1)
    if not np.array_equal(ranked[at], corners):
        return None
    return v[order[at]].reshape(-1, 3, 3)


def _surface_samples(tri: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """(count, 3) points on the triangles tri (F, 3, 3), area-weighted: `trimesh.sample.sample_surface`'s
    method with its arithmetic and random stream (`np.random.default_rng(seed)`), so the same points,
    without trimesh's import (about 0.5 CPU s before the first frame)."""
    vectors = tri[:, 1:, :] - tri[:, :2, :]
    cross = np.cross(vectors[:, 0], vectors[:, 1])
    weight_cum = np.cumsum(np.sqrt((cross**2).sum(axis=1)) / 2.0)
    random = np.random.default_rng(seed).random
    face_index = np.searchsorted(weight_cum, random(count) * weight_cum[-1])
    origins = tri[:, 0]
    edges = tri[:, 1:] - origins[:, None, :]
    origins, edges = origins[face_index], edges[face_index]
    lengths = random((len(edges), 2, 1))
    # the sums over the axis of 2 written out (numpy's reduction of two values is their sum, in that order; a
    # reduction over a short middle axis costs several times more)
    fold = lengths[:, 0, 0] + lengths[:, 1, 0] > 1.0  # outside the triangle: folded back into it
    lengths[fold] -= 1.0  # in place: the same values as trimesh's np.where of two whole copies
    np.abs(lengths, out=lengths)
    out = edges[:, 0] * lengths[:, 0]
    out += edges[:, 1] * lengths[:, 1]
    out += origins
    return out
