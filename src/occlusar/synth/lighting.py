"""Lit renders of a synthetic scene (`synth --light sun|lamp`): a sky-like ambient plus one key light with
ray-cast shadows, and the truth of that light.

Colour = albedo x (ambient SH(n) + key x max(0, n . l) x visibility), in linear RGB (the model of
`occlusar.light.model`), then encoded with the same gamma. The albedo is pyrender's unlit base colour
(textures, 4x multisampled); normals and points are ray cast through the pixel centres (Open3D), and
visibility by shadow rays sampled over the light's size (soft edges). The ambient is not occluded (no
ambient occlusion in these renders). Virtual objects, where drawn, get the same light plus the modest
highlight `light.model.SPECULAR`.
"""

from __future__ import annotations

import numpy as np

from ..light.model import SPECULAR, KeyLight, SceneLight, shade, to_linear, to_srgb8
from ..light.sh import gradient_sh
from ..light.visibility import ShadowRays

LIGHTS = ("none", "sun", "lamp")
LIGHT_SEED = 7919
"""The light is drawn from its own generator (seed + LIGHT_SEED): the scene's geometry and textures stay the
same with and without --light."""
SHADOW_SAMPLES = 6


def truth_light(kind: str, seed: int, centre: np.ndarray) -> SceneLight:
    """The scene's light: a sky-like ambient (brighter from above, faintly blue) and a sun or a lamp in front
    of the scene (so its shadows fall on the floor and wall the cameras see), drawn from `seed`."""
    rng = np.random.default_rng(seed + LIGHT_SEED)
    sky = np.array([0.92, 0.97, 1.08])
    sh = gradient_sh(0.16 * sky, 0.30 * sky)
    warm = (1.0, 0.93, 0.82)
    if kind == "sun":
        # from the cameras' side (-y), 35-75 degrees off to the left or right: shadows fall sideways, in view
        az = np.radians(rng.choice([-1.0, 1.0]) * rng.uniform(35, 75))
        el = np.radians(rng.uniform(35, 60))
        d = np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])
        key = KeyLight("directional", tuple(d), warm, float(rng.uniform(0.8, 1.1)), size=0.01)
    elif kind == "lamp":
        pos = np.array(
            [rng.choice([-1.0, 1.0]) * rng.uniform(0.8, 1.8), rng.uniform(-1.8, -0.9), rng.uniform(1.9, 2.5)]
        )
        ref = float(np.linalg.norm(pos - centre))
        d = (pos - centre) / ref
        key = KeyLight("point", tuple(d), warm, float(rng.uniform(0.9, 1.2)), tuple(pos), ref, size=0.08)
    else:
        raise ValueError(kind)
    return SceneLight(sh, (key,), "truth", {"source": f"synth --light {kind}"}).with_relative()


class LitRenderer:
    """Renders lit colour frames: pyrender gives the real scene's albedo, ray casting the geometry and shadows.

    `renderer` holds the real meshes named `real`; `real_mesh` is their union (trimesh, world frame);
    `virtual` {name: (trimesh, base colour (3,) 0-1 as in its MTL)} are the objects of the truth frames.
    `seed` fixes the penumbra sampling.
    """

    def __init__(self, renderer, real: list[str], real_mesh, virtual: dict, light: SceneLight, seed: int = 0):
        import trimesh

        self.renderer, self.real, self.light, self.seed = renderer, list(real), light, seed
        self.real_rays = ShadowRays(real_mesh.vertices, real_mesh.faces)
        self.virtual_rays = None
        if virtual:
            parts = [m for m, _ in virtual.values()]
            v = trimesh.util.concatenate(parts)
            self.virtual_rays = ShadowRays(v.vertices, v.faces)
            counts = [len(m.faces) for m in parts]
            colours = np.array([c for _, c in virtual.values()], np.float64)
            self._face_albedo = np.repeat(to_linear(255.0 * colours), counts, axis=0)

    def _visibility(self, pts: np.ndarray, n: np.ndarray, with_virtual: bool) -> np.ndarray | None:
        """(N, K) seen fraction of each key light; `with_virtual`: the virtual objects block it too."""
        if not self.light.keys:
            return None
        cols = []
        for key in self.light.keys:
            seen = np.zeros(len(pts))
            for s in range(SHADOW_SAMPLES):  # one sample at a time: a ray blocked by either mesh is blocked
                ok = self.real_rays.visibility(pts, n, key, SHADOW_SAMPLES, self.seed, sample=s) > 0
                if with_virtual:
                    ok &= self.virtual_rays.visibility(pts, n, key, SHADOW_SAMPLES, self.seed, sample=s) > 0
                seen += ok
            cols.append(seen / SHADOW_SAMPLES)
        return np.stack(cols, 1)

    def render(
        self, K: np.ndarray, cam_from_world: np.ndarray, width: int, height: int, with_virtual: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """The lit frame (H, W, 3) uint8 of the real scene; with the virtual objects (and `with_virtual`) also
        the truth frame (H, W, 3) uint8 with them physically present and a boolean (H, W) of the pixels whose
        centre sees one; else None, None."""
        albedo_rgb, _ = self.renderer.render(K, cam_from_world, width, height, only=self.real, flat=True)
        rays = self.real_rays.caster.pixel_rays(K, cam_from_world, width, height)
        origin, d_world = rays[0, :3].astype(np.float64), rays[:, 3:].astype(np.float64)
        view = -d_world / np.linalg.norm(d_world, axis=1, keepdims=True)
        hit = self.real_rays.caster.cast_rays(rays)
        t_real = hit["t_hit"].astype(np.float64)
        albedo = to_linear(albedo_rgb.reshape(-1, 3)).astype(np.float64)
        n = _facing(hit["primitive_normals"].astype(np.float64), view)
        ok = np.isfinite(t_real)
        pts = origin + d_world * np.where(ok, t_real, 0)[:, None]
        idx = np.nonzero(ok)[0]
        plain = np.zeros((len(ok), 3))
        plain[idx] = shade(albedo[idx], n[idx], pts[idx], self.light, self._visibility(pts[idx], n[idx], False))
        plain8 = to_srgb8(plain).reshape(height, width, 3)
        if self.virtual_rays is None or not with_virtual:
            return plain8, None, None
        vh = self.virtual_rays.caster.cast_rays(rays)
        t_v = vh["t_hit"].astype(np.float64)
        on_v = np.isfinite(t_v) & (t_v < np.where(ok, t_real, np.inf))
        # pixels whose light the objects may change: themselves, and real points whose shadow rays they block
        both = plain.copy()
        vi = np.nonzero(on_v)[0]
        pv = origin + d_world[vi] * t_v[vi, None]
        nv = _facing(vh["primitive_normals"].astype(np.float64)[vi], view[vi])
        av = self._face_albedo[vh["primitive_ids"].astype(np.int64)[vi]]
        visv = self._visibility(pv, nv, True)
        both[vi] = shade(av, nv, pv, self.light, visv) + shade(
            np.zeros_like(av), nv, pv, self.light, visv, view[vi], SPECULAR
        )
        ri = np.nonzero(ok & ~on_v)[0]
        if self.light.keys:
            shadowed = np.zeros(len(ri), bool)
            for key in self.light.keys:
                shadowed |= self.virtual_rays.visibility(pts[ri], n[ri], key, SHADOW_SAMPLES, self.seed) < 1
            ri = ri[shadowed]
            both[ri] = shade(albedo[ri], n[ri], pts[ri], self.light, self._visibility(pts[ri], n[ri], True))
        return plain8, to_srgb8(both).reshape(height, width, 3), on_v.reshape(height, width)


def _facing(normals: np.ndarray, view: np.ndarray) -> np.ndarray:
    """Face normals (N, 3) turned to the side the camera sees (view: (N, 3) towards the camera)."""
    flip = np.sum(normals * view, axis=1) < 0
    normals[flip] *= -1
    return normals
