"""The virtual objects' shadows on the real scene, by differential rendering: which frame pixels darken, how much.

Computed once per run (the objects and the light are static in the world), from depth renders of the run's
renderer (`view.offscreen.Renderer` through `OcclusionRenderer`: no second renderer):

* the key light's shadow map: a camera at the light (a lamp's position, or far along a sun's direction,
  nearly orthographic) framing the objects renders their depth and the scene mesh's. A scene texel is
  shadowed where an object lies between it and the light; the shadow is blurred by a width that grows with
  the gap between object and surface times the light's angular size (soft edges, sharp at contact). Its
  strength per channel is the key's share of the light there: key x cos / (ambient SH(n) + key x cos).
* the real scene's shadow on the objects: an object's visible pixel whose point lies beyond the scene's
  surface in the key's map shows its ambient-lit colour (`LightPass.after`);
* the contact shadow: the objects' bottoms seen from below and the scene's surface seen from above; where an
  object hangs low over the surface the ambient is occluded, fading with the gap (ambient occlusion under
  the objects, drawn with or without a key light).

Per frame (`ShadowCaster.factor`): the scene mesh's depth in the image region the shadows can reach gives
each pixel's surface point (so only surfaces visible in the frame darken, real things in front included);
the point is looked up in both maps and the frame there is multiplied by
``(1 - rho) (1 - ao) + rho (1 - shadow)`` per channel (rho: the key's share; 0 where the real scene already
keeps the key from that point), in linear radiance. With the array renderer those lookups run in a shader
(`view.gl.ArrayRenderer.render_factor`, the maps as float textures), `darkening` being their reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import invert, world_from_cam_looking_at
from ..light.model import GAMMA, KeyLight, SceneLight
from ..light.sh import sh_eval

MAP_PX = 256
"""Side of the light-space maps (texels)."""
FAR = 40.0
"""A sun's camera stands this many object radii away (its rays within 1.5 degrees of parallel)."""
CONTACT_STRENGTH = 0.45
"""The contact shadow's darkening of the ambient where an object touches the surface."""
CONTACT_SIZE = 0.15
"""Its blur, and the gap over which it fades, as a fraction of the objects' size."""
FAINT = 1.0 - (253.5 / 255.0) ** GAMMA
"""Darkening (linear radiance) below this is not drawn: the gamma-encoded factor stays at 254 / 255 or above,
a pixel moves by at most one grey level. The contact shadow's blur and the key's penumbra fade through such
values over a wide ring (about three quarters of the darkened pixels of the generated lamp and sun scenes),
which every frame rendered and resampled for nothing visible."""
GROUP_GAP = 9
"""Texels of a map that darken and lie within this many of one another form one group (`reach_groups`)."""


@dataclass(frozen=True)
class MapView:
    """A pinhole camera of a light-space map: K (3, 3) COLMAP convention, cam_from_world (4, 4), size px."""

    K: np.ndarray
    cam_from_world: np.ndarray
    size: int
    znear: float
    zfar: float

    def project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (N, 3) world -> texel coordinates (N, 2) (array index convention) and depth z (N,)."""
        x, y, z = _rigid_columns(X, self.cam_from_world)
        K = self.K
        out = np.empty((len(z), 2))
        with np.errstate(divide="ignore", invalid="ignore"):  # column by column, the same arithmetic as on (N, 2)
            out[:, 0] = x / z * K[0, 0] + K[0, 2] - 0.5
            out[:, 1] = y / z * K[1, 1] + K[1, 2] - 0.5
        return out, z

    def unproject(self, depth: np.ndarray) -> np.ndarray:
        """World points (S, S, 3) of a depth map (S, S) of this camera (nan where empty)."""
        s, K = self.size, self.K
        # the rays filled in place (a meshgrid and a stack of the same values cost a third of the call)
        d = np.empty((s, s, 3))
        d[..., 0] = ((np.arange(s) + 0.5 - K[0, 2]) / K[0, 0])[None, :]
        d[..., 1] = ((np.arange(s) + 0.5 - K[1, 2]) / K[1, 1])[:, None]
        d[..., 2] = 1.0
        d *= depth[..., None]
        world_from_cam = invert(self.cam_from_world)
        X = d @ world_from_cam[:3, :3].T
        X += world_from_cam[:3, 3]
        X[depth <= 0] = np.nan
        return X


def rigid(X: np.ndarray, T: np.ndarray) -> np.ndarray:
    """T (4, 4) applied to points X (N, 3), column by column: a (N, 3) x (3, 3) product through a threaded
    BLAS costs far more than it computes on a busy machine."""
    return np.stack(_rigid_columns(X, T), 1)


def _rigid_columns(X: np.ndarray, T: np.ndarray) -> list[np.ndarray]:
    """`rigid`'s three result columns (N,) each, unstacked."""
    R, t = T[:3, :3], T[:3, 3]
    x, y, z = X[:, 0], X[:, 1], X[:, 2]
    return [x * R[k, 0] + y * R[k, 1] + z * R[k, 2] + t[k] for k in range(3)]


def map_view(eye: np.ndarray, target: np.ndarray, radius: float, reach: float, size: int = MAP_PX) -> MapView:
    """A camera at `eye` looking at `target` whose view covers a ball of `radius` there; depths up to
    `reach` beyond the target."""
    dist = float(np.linalg.norm(target - eye))
    d = (target - eye) / dist
    up = (0.0, 0.0, 1.0) if abs(d[2]) < 0.95 else (0.0, 1.0, 0.0)
    half = min(radius / max(dist, 1e-9), np.tan(np.radians(75)))
    f = size / 2 / half
    K = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])
    return MapView(
        K, invert(world_from_cam_looking_at(eye, target, up)), size, max(dist - 2 * radius, 1e-3 * dist), dist + reach
    )


def _blur(img: np.ndarray, sigma: float) -> np.ndarray:
    import cv2

    return cv2.GaussianBlur(img, (0, 0), sigma) if sigma > 0.3 else img


def _sample(img: np.ndarray, uv: np.ndarray, fill: float = 0.0) -> np.ndarray:
    """Bilinear samples (N,) or (N, C) of img (S, S[, C]) at texel coordinates uv (N, 2)."""
    import cv2

    n = len(uv)
    cols = 1024  # remap's maps are images (at most 32767 on a side)
    rows = max(-(-n // cols), 1)
    m = np.full((rows * cols, 2), -10.0, np.float32)
    m[:n] = uv
    m = m.reshape(rows, cols, 2)
    out = cv2.remap(
        np.ascontiguousarray(img, np.float32),
        m[..., 0],
        m[..., 1],
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=fill,
    )
    return out.reshape(rows * cols, *img.shape[2:])[:n]


def _normals(X: np.ndarray) -> np.ndarray:
    """Unit normals (S, S, 3) of a map's world points (S, S, 3) (nan where undefined)."""
    du = np.gradient(X, axis=1)
    dv = np.gradient(X, axis=0)
    n = np.cross(du, dv)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


@dataclass
class MapRenders:
    """The depth renders (S, S) float32 (0 = empty) the maps are made of (`render_maps`), with their cameras:
    the key light's view of the objects and of the scene (None without a key), the contact views' scene seen
    from above and objects seen from below; and what they were framed by (the objects' centre (3,), radius,
    the scene's size, the light and its key (or None), the map side S)."""

    light: SceneLight
    key: KeyLight | None
    centre: np.ndarray
    radius: float
    size: int
    key_view: MapView | None
    key_objects: np.ndarray | None
    key_scene: np.ndarray | None
    above: MapView
    below: MapView
    above_scene: np.ndarray
    below_objects: np.ndarray


def render_maps(
    render_depth,
    objects: list[str],
    scene: list[str],
    hull: np.ndarray,
    light: SceneLight,
    scene_size: float,
    key_shadows: bool = True,
    size: int = MAP_PX,
) -> MapRenders:
    """The maps' depth renders (the renderer's part of `ShadowMaps`, the rest is computing on them).
    `render_depth(view, names)` renders a MapView's depth (S, S) of the named meshes; `objects`/`scene` are the
    renderer's names of the virtual objects and of the scene mesh's chunks; `hull` (M, 3) the objects' hull
    vertices, world frame; `size` S the maps' texels a side."""
    centre = (hull.min(0) + hull.max(0)) / 2
    radius = float(np.linalg.norm(hull.max(0) - hull.min(0))) / 2
    key = light.keys[0] if (light.keys and key_shadows) else None
    key_view = key_objects = key_scene = None
    if key is not None:
        eye = (
            np.asarray(key.position, np.float64)
            if key.kind == "point"
            else centre + FAR * radius * np.asarray(key.direction, np.float64)
        )
        margin = 1.15 + 2 * np.tan(max(key.size, 0.0) if key.kind != "point" else 0.0)
        key_view = map_view(eye, centre, radius * margin, scene_size * 2, size)
        key_objects = render_depth(key_view, objects)
        key_scene = render_depth(key_view, scene)
    up = np.array([0.0, 0.0, 1.0])
    reach = radius * (1 + 6 * CONTACT_SIZE)
    above = map_view(centre + FAR * radius * up, centre, reach, scene_size * 2, size)
    below = map_view(centre - FAR * radius * up, centre, reach, scene_size * 2, size)
    above_scene = render_depth(above, scene)
    below_objects = render_depth(below, objects)
    return MapRenders(
        light, key, centre, radius, size, key_view, key_objects, key_scene, above, below, above_scene, below_objects
    )


class ShadowMaps:
    """The light-space maps of one run (module doc), computed from `render_maps`' depth renders (the renders
    in the renderer's thread, this in any other)."""

    def __init__(self, renders: MapRenders):
        self._build(renders)

    def _build(self, r: MapRenders) -> None:
        self.light = r.light
        self.object_size = 2 * r.radius
        self.key = r.key
        self.key_view = self.shadow = self.receiver_depth = None
        if self.key is not None:
            self._key_maps(r.key_view, r.key_objects, r.key_scene, r.size)
        self._contact_maps(r.above, r.below, r.above_scene, r.below_objects, r.centre, r.radius, r.size)
        self._lookup_textures()

    def _key_maps(self, view: MapView, occ: np.ndarray, rec: np.ndarray, size: int):
        key = self.key
        covered = (occ > 0) & ((rec <= 0) | (occ < rec * (1 - 1e-3)))
        gap = np.where(covered, rec - occ, 0.0)
        gap[rec <= 0] = 0.0
        # the blocker's gap near the shadow's edges, for the texels just outside it (the outer penumbra)
        import cv2

        tan_size = (
            key.size / max(np.median(occ[occ > 0]) if np.any(occ > 0) else 1.0, 1e-9)
            if key.kind == "point"
            else np.tan(key.size)
        )
        texel = 1.0 / view.K[0, 0] * np.where(rec > 0, rec, np.median(rec[rec > 0]) if np.any(rec > 0) else 1.0)
        sigma = gap * tan_size / np.maximum(texel, 1e-12)
        spread = int(min(np.ceil(3 * sigma.max()), size // 4)) * 2 + 1 if sigma.max() > 0 else 1
        sigma = cv2.dilate(sigma.astype(np.float32), np.ones((spread, spread), np.uint8))
        self.shadow = _variable_blur(covered.astype(np.float32), sigma)
        self.shadow[rec <= 0] = 0.0
        self.key_view, self.receiver_depth = view, rec.astype(np.float32)

    def _contact_maps(self, above: MapView, below: MapView, rec: np.ndarray, bottom: np.ndarray, centre, radius, size):
        X = above.unproject(rec)
        self._above_points = X  # for `reach_groups`
        flat = np.nan_to_num(X.reshape(-1, 3))
        uv, _ = below.project(flat)
        zb = _sample(np.where(bottom > 0, bottom, 0).astype(np.float32), uv)
        ok = (zb > 0) & (rec.reshape(-1) > 0)
        z_bottom = (centre[2] - FAR * radius) + zb  # the below camera looks straight up: depth = height gain
        gap = np.where(ok, z_bottom - flat[:, 2], np.inf)
        h0 = CONTACT_SIZE * self.object_size
        w = np.where(ok & (gap > -0.02 * self.object_size), np.exp(-np.clip(gap, 0, None) / h0), 0.0)
        texel = (FAR * radius) / above.K[0, 0]
        w = w.reshape(size, size).astype(np.float32)
        sigma = h0 / texel
        ao = _blur(w, sigma)
        # the blur spreads the shadow sideways; a surface standing higher than the bottoms it comes from (the
        # top of a real box next to the object) is not under them: fade it by its height above those bottoms
        zb_img = np.where(w > 0, z_bottom.reshape(size, size), 0).astype(np.float32)
        near_bottom = _blur(zb_img * w, sigma) / np.maximum(ao, 1e-6)
        above_bottom = np.clip(np.nan_to_num(X[..., 2], nan=-np.inf) - near_bottom, 0, None)
        ao = ao * np.exp(-above_bottom / h0)
        self.contact = (CONTACT_STRENGTH * np.clip(1.5 * ao, 0, 1)).astype(np.float32)
        self.contact_view, self.contact_top = above, rec.astype(np.float32)

    def reach_groups(self, count: int = 4000) -> list[np.ndarray]:
        """World points (N_i, 3) (about `count` in all) of where the frame can darken, one array per group of
        texels: the texels of either map whose darkening is drawn (`FAINT` or more) and their neighbours,
        grouped where they lie within `GROUP_GAP` texels of one another in their map (each object's shadow
        and contact shadow apart from another's far away: their image is one rectangle each frame renders,
        not the one around them all)."""
        import cv2

        groups = []
        for view, tex, rec, X in (
            (self.key_view, self.key_tex, self.receiver_depth, self._key_points),
            (self.contact_view, self.contact_tex, self.contact_top, self._above_points),
        ):
            if view is None:
                continue
            # the texels whose darkening is drawn and their neighbours (a bilinear lookup between such a texel
            # and the next one darkens)
            drawn = (tex[..., :-1].max(-1) if tex.shape[-1] > 2 else tex[..., 0]) > 0
            if tex is self.contact_tex and self.key_tex is not None:
                # with a key the contact map darkens only the points the key's map does not see (`darkening`):
                # elsewhere the key's texels hold it, times the ambient's share
                drawn &= ~self._key_sees(X)
            m = _grown(drawn) & (rec > 0)
            if not m.any():
                continue
            near = cv2.dilate(m.view(np.uint8), np.ones((GROUP_GAP, GROUP_GAP), np.uint8))
            _, labels = cv2.connectedComponents(near, connectivity=8)
            labels = labels[m]
            P = X[m]  # the maps' own points (`unproject` of rec, computed once in `_build`): the same there
            order = np.argsort(labels, kind="stable")
            cuts = np.flatnonzero(np.diff(labels[order])) + 1
            groups += np.split(P[order], cuts)
        if not groups:
            return []
        # a random subset of `count` points in all, in proportion, and a few of every group
        total = sum(len(g) for g in groups)
        rng = np.random.default_rng(0)
        return [g[rng.permutation(len(g))[: max(-(-count * len(g) // total), min(len(g), 8))]] for g in groups]

    def _key_sees(self, X: np.ndarray) -> np.ndarray:
        """(S, S) bool: the key's map sees the world points X (S, S, 3) (nan: no point), `darkening`'s test,
        shrunk by one texel (the points beside those it does not see count as unseen)."""
        flat = X.reshape(-1, 3)
        ok = np.isfinite(flat).all(1)
        uv, z = self.key_view.project(np.where(ok[:, None], flat, 0.0))
        rec = _sample(self.key_tex[..., 3], uv)
        seen = ok & (rec > 0) & (z > 0) & (z <= rec * 1.01 + 1e-3 * self.object_size)
        return ~_grown(~seen.reshape(X.shape[:2]))

    def in_real_shadow(self, X: np.ndarray) -> np.ndarray:
        """(N,) bool: the scene mesh keeps the key light from points X (N, 3) (world frame) of the objects."""
        if self.key_view is None:
            return np.zeros(len(X), bool)
        uv, z = self.key_view.project(X)
        rec = _sample(self.receiver_depth, uv)
        return (rec > 0) & (z > rec * 1.01 + 1e-2 * self.object_size)

    def _lookup_textures(self) -> None:
        """The maps packed for one bilinear lookup each per frame (`darkening`): the contact map as (S, S, 2)
        [darkening, surface depth], and the key map as (S, S, 4) [the whole darkening (3) of the surface the
        light sees at that texel, contact shadow included, its depth]. The contact term of a key texel is
        looked up once here at the texel's own surface point, not per frame at every pixel's; the key's
        share is computed only at the texels that darken."""
        faint = np.where(self.contact >= FAINT, self.contact, 0.0)  # (`FAINT`: not drawn)
        self.contact_tex = np.ascontiguousarray(np.dstack([faint, self.contact_top]), np.float32)
        self.key_tex = self._key_points = None
        if self.key_view is None:
            return
        rec = self.receiver_depth
        tex = np.zeros(rec.shape + (4,), np.float32)  # [darkening (3), depth]
        X = self._key_points = self.key_view.unproject(rec)
        # flat texel indices: a gather or scatter by one index array costs a fraction of one by two
        at = np.flatnonzero(rec > 0)
        points, shadow = X.reshape(-1, 3), self.shadow.reshape(-1)
        ao = self._contact_at(points[at])
        some = (ao > 1e-3) | (shadow[at] > 1e-3)
        at, ao = at[some], ao[some]
        if len(at):
            ys, xs = np.divmod(at, rec.shape[1])
            rho = _key_share(X, ys, xs, points[at], self.key, self.light)
            dark = (1 - rho) * ao[:, None] + rho * shadow[at, None]
            dark[np.maximum(np.maximum(dark[:, 0], dark[:, 1]), dark[:, 2]) < FAINT] = 0.0  # (`FAINT`)
            tex.reshape(-1, 4)[at, :3] = dark
        tex[..., 3] = rec
        self.key_tex = tex

    def _contact_at(self, X: np.ndarray) -> np.ndarray:
        """The contact shadow's darkening of the ambient (N,) at surface points X (N, 3), world frame."""
        uv, z = self.contact_view.project(X)
        out = np.zeros(len(X), np.float32)
        # sampled only where a bilinear sample of the contact map can be non-zero (its non-zero texels' box,
        # one texel wider): elsewhere the sample is 0 and so is the result
        ys, xs = np.nonzero(self.contact > 0)
        if len(ys) == 0:
            return out
        near = (
            (uv[:, 0] > xs.min() - 1)
            & (uv[:, 0] < xs.max() + 1)
            & (uv[:, 1] > ys.min() - 1)
            & (uv[:, 1] < ys.max() + 1)
        )
        idx = np.nonzero(near)[0]
        if len(idx) == 0:
            return out
        uv, z = uv[idx], z[idx]
        top = _sample(self.contact_top, uv)
        on_top = (top > 0) & (np.abs(z - top) < 0.05 * self.object_size)
        out[idx] = np.where(on_top, _sample(self.contact, uv), 0.0)
        return out

    def darkening(self, depth: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray, grey: bool = False) -> np.ndarray:
        """The darkening (h, w, 3) float32 of linear radiance, 1 - factor (module doc), of a frame camera's
        depth image (h, w) of the scene mesh (0 = empty; K (3, 3) COLMAP convention, cam_from_world (4, 4)).
        `grey`: without a key light (the contact shadow alone, the same in every channel) one channel,
        (h, w, 1).

        Per pixel: its surface point is carried into each map's camera with one 4 x 4 transform and looked
        up once (`_lookup_textures`); the key's darkening where the key's map sees that point, else the
        contact shadow alone (rho = 0: the real scene keeps the key from the point)."""
        h, w = depth.shape
        z = depth.astype(np.float32)
        x = ((np.arange(w, dtype=np.float32) + 0.5 - K[0, 2]) / K[0, 0])[None, :] * z
        y = ((np.arange(h, dtype=np.float32) + 0.5 - K[1, 2]) / K[1, 1])[:, None] * z
        world_from_cam = invert(cam_from_world)
        out = np.zeros((h, w, 1 if grey and self.key_tex is None else 3), np.float32)
        rest = z > 0  # the pixels the key's map does not explain: the contact shadow alone
        if self.key_tex is not None:
            tex, zk = _lookup(self.key_tex, self.key_view, self.key_view.cam_from_world @ world_from_cam, x, y, z)
            rec = tex[..., 3]
            lit = rest & (rec > 0) & (zk <= rec * 1.01 + 1e-3 * self.object_size)  # what the light sees
            np.copyto(out, tex[..., :3], where=lit[..., None])  # one pass (a masked gather costs 3x)
            rest &= ~lit
        if self.key_tex is None:  # the contact shadow alone at every pixel: looked up on the grid itself
            tex, zc = _lookup(
                self.contact_tex, self.contact_view, self.contact_view.cam_from_world @ world_from_cam, x, y, z
            )
            on_top = rest & (tex[..., 1] > 0) & (np.abs(zc - tex[..., 1]) < 0.05 * self.object_size)
            out[:] = np.where(on_top, tex[..., 0], 0.0)[..., None]
            return np.clip(out, 0.0, 1.0, out=out)
        ys, xs = np.nonzero(rest)
        if len(ys):  # most pixels are lit where a key shines: the contact map only for the others
            n, cols = len(ys), 1024  # remap's maps are images (at most 32767 on a side)
            rows = -(-n // cols)
            pts = [np.resize(a[ys, xs], rows * cols).reshape(rows, cols) for a in (x, y, z)]
            tex, zc = _lookup(
                self.contact_tex, self.contact_view, self.contact_view.cam_from_world @ world_from_cam, *pts
            )
            tex, zc = tex.reshape(rows * cols, 2)[:n], zc.reshape(-1)[:n]
            on_top = (tex[:, 1] > 0) & (np.abs(zc - tex[:, 1]) < 0.05 * self.object_size)
            out[ys, xs] = np.where(on_top, tex[:, 0], 0.0)[:, None]
        return np.clip(out, 0.0, 1.0, out=out)


def _grown(m: np.ndarray) -> np.ndarray:
    """(S, S) bool m grown by one texel (its 8 neighbours)."""
    import cv2

    return cv2.dilate(m.view(np.uint8), np.ones((3, 3), np.uint8)).view(bool)


def _lookup(tex: np.ndarray, view: MapView, T: np.ndarray, x, y, z) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear samples (h, w, C) of a map's texture tex (S, S, C) at frame points (x, y, z) (each (h, w),
    camera frame) carried into the map's camera by T (4, 4), and their depth there (h, w) (0 outside)."""
    import cv2

    T = np.asarray(T, np.float32)  # float32 throughout: the tests' tolerances are 1 % of a depth
    zm = T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3]
    front = zm > 0
    behind = ~front
    inv = np.zeros(zm.shape, np.float32)
    np.divide(1.0, zm, out=inv, where=front)  # 1 / zm in front, 0 behind
    # K's entries are float64: the texel coordinates are computed in float64, then stored as float32
    u = ((T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3]) * inv * view.K[0, 0] + (view.K[0, 2] - 0.5)).astype(
        np.float32
    )
    v = ((T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3]) * inv * view.K[1, 1] + (view.K[1, 2] - 0.5)).astype(
        np.float32
    )
    u[behind] = -10.0
    v[behind] = -10.0
    out = cv2.remap(tex, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.reshape(u.shape + tex.shape[2:]), zm


def _key_share(
    X: np.ndarray, ys: np.ndarray, xs: np.ndarray, P: np.ndarray, key: KeyLight, light: SceneLight
) -> np.ndarray:
    """(N, 3) float32 key x cos / (ambient SH(n) + key x cos) at the texels (ys, xs) (N,) of a map's world
    points X (S, S, 3) (nan where empty), P = X[ys, xs] (the normals from their neighbours, on the texels'
    bounding box). At every texel: on a 2x coarser grid, resized, the shadow IoU of a generated sun scene
    fell from 0.739 to 0.730 (receiver edges)."""
    y0, y1 = max(ys.min() - 1, 0), min(ys.max() + 2, X.shape[0])
    x0, x1 = max(xs.min() - 1, 0), min(xs.max() + 2, X.shape[1])
    n = _normals(X[y0:y1, x0:x1])[ys - y0, xs - x0]
    towards = (np.asarray(key.position) - P) if key.kind == "point" else np.broadcast_to(key.direction, P.shape)
    towards = towards / _norms(towards)[:, None]
    # n . towards once: with n turned to face the light it is |n . towards| (negation is exact); the sums
    # over the last axis of 3 written out in numpy's order (a reduction over a short axis costs far more)
    dot = _dots(n, towards)
    n = np.where((dot < 0)[:, None], -n, n)
    cos = np.clip(np.where(dot < 0, -dot, dot), 0, None)
    amb = np.clip(sh_eval(light.sh, np.nan_to_num(n)), 1e-6, None)
    fall = key.falloff(P)[:, None] if key.kind == "point" else 1.0
    k = key.radiance()[None] * fall * cos[:, None]
    return np.nan_to_num(k / (amb + k)).astype(np.float32)


def _dots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) row-wise dot products of a, b (N, 3): `np.sum(a * b, axis=-1)` (the same order: (0 + 1) + 2)."""
    return (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]) + a[:, 2] * b[:, 2]


def _norms(a: np.ndarray) -> np.ndarray:
    """(N,) row lengths of a (N, 3): `np.linalg.norm(a, axis=-1)`, the same arithmetic."""
    return np.sqrt(_dots(a, a))


def _variable_blur(img: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """img (S, S) blurred per texel by sigma (S, S) texels: interpolated between a stack of fixed blurs
    (the widest on a coarser grid, resized: a wide Gaussian of a smooth image loses nothing there)."""
    levels = [0.0, 0.75, 1.5, 3.0, 6.0, 12.0, 24.0]
    stack = np.stack([_coarse_blur(img, s) for s in levels])
    s = np.clip(sigma, 0, levels[-1])
    hi = np.clip(np.searchsorted(levels, s, side="right"), 1, len(levels) - 1)
    lo = hi - 1
    lv = np.asarray(levels)
    t = np.clip((s - lv[lo]) / (lv[hi] - lv[lo]), 0, 1)
    # the two levels of each texel gathered along the stack's axis (three index arrays cost several times more)
    return (1 - t) * np.take_along_axis(stack, lo[None], 0)[0] + t * np.take_along_axis(stack, hi[None], 0)[0]


def _coarse_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """`_blur` of img (S, S); from sigma 6 texels on, on a grid sigma / 3 times coarser (at most 4x). The
    penumbra stack only: the contact shadow keeps the full-size blur (its tail decides the flat sample)."""
    import cv2

    f = int(min(4, sigma // 3)) if sigma >= 6 else 1
    if f <= 1 or min(img.shape) < 8 * f:
        return _blur(img, sigma)
    h, w = img.shape
    small = cv2.resize(img, (w // f, h // f), interpolation=cv2.INTER_AREA)
    return cv2.resize(_blur(small, sigma / f), (w, h), interpolation=cv2.INTER_LINEAR)


def apply_factor(rgb: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """uint8 pixels (N, 3) times a linear-radiance factor (N, 3) (gamma-encoded: factor ** (1 / GAMMA))."""
    return np.clip(rgb.astype(np.float32) * factor ** (1.0 / GAMMA) + 0.5, 0, 255).astype(np.uint8)


def as_key(light: SceneLight) -> KeyLight | None:
    """The key light whose shadow is drawn (the first), None for ambient only."""
    return light.keys[0] if light.keys else None
