"""The shadow maps' per-frame darkening on an analytic scene (a ball resting on a floor, depth images ray-cast
in numpy, no renderer): the key's shadow falls away from the light, the contact shadow sits under the ball,
nothing darkens far from it."""

import numpy as np

from occlusar.composite.shadows import MapView, ShadowMaps, render_maps
from occlusar.geometry import cam_from_world_looking_at, invert
from occlusar.light.model import KeyLight, SceneLight
from occlusar.light.sh import constant_sh

BALL, R = np.array([0.0, 0.0, 0.1]), 0.1


def _depth(K: np.ndarray, cfw: np.ndarray, w: int, h: int, floor: bool, ball: bool) -> np.ndarray:
    """Depth (h, w) along the optical axis of the floor z = 0 and / or the ball, 0 where neither."""
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    wfc = invert(cfw)
    dw, c = d @ wfc[:3, :3].T, wfc[:3, 3]  # ray c + t dw: t is the depth (d's z is 1)
    t = np.full((h, w), np.inf)
    if floor:
        tf = -c[2] / np.where(np.abs(dw[..., 2]) > 1e-12, dw[..., 2], np.nan)
        t = np.where(np.nan_to_num(tf, nan=-1) > 0, tf, t)
    if ball:
        oc = c - BALL
        a, b, q = np.sum(dw * dw, -1), 2 * dw @ oc, oc @ oc - R * R
        disc = b * b - 4 * a * q
        tb = (-b - np.sqrt(np.clip(disc, 0, None))) / (2 * a)
        t = np.where((disc > 0) & (tb > 0) & (tb < t), tb, t)
    return np.where(np.isfinite(t), t, 0).astype(np.float32)


def _maps(light: SceneLight) -> ShadowMaps:
    def render_depth(view: MapView, names: list[str]) -> np.ndarray:
        return _depth(view.K, view.cam_from_world, view.size, view.size, "floor" in names, "ball" in names)

    hull = BALL + R * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return ShadowMaps(render_maps(render_depth, ["ball"], ["floor"], hull, light, scene_size=4.0, size=128))


def _frame_darkening(maps: ShadowMaps, points: np.ndarray) -> np.ndarray:
    """The darkening (N, 3) the frame shows at floor points (N, 3) seen from a camera above and aside."""
    cfw = cam_from_world_looking_at([1.2, -1.5, 1.4], [0.0, 0.0, 0.0])
    K = np.array([[150.0, 0, 160], [0, 150.0, 120], [0, 0, 1]])
    dark = maps.darkening(_depth(K, cfw, 320, 240, True, False), K, cfw)
    Xc = points @ cfw[:3, :3].T + cfw[:3, 3]
    uv = Xc[:, :2] / Xc[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
    return dark[uv[:, 1].astype(int), uv[:, 0].astype(int)]


def test_the_key_shadow_falls_away_from_the_light_and_nothing_darkens_far_off():
    sun = KeyLight("directional", (0.6, 0.0, 0.8), intensity=0.6, size=0.01)
    maps = _maps(SceneLight(constant_sh([0.15] * 3), (sun,)).with_relative())
    # the ball's shadow on the floor: centred at x = -0.1 x 0.6 / 0.8, from -0.2 to 0.05 along x
    d = _frame_darkening(maps, np.array([[-0.12, 0.0, 0.0], [0.3, 0.0, 0.0], [-0.12, 0.4, 0.0], [1.0, 1.0, 0.0]]))
    share = 0.6 * 0.8 / (0.15 + 0.6 * 0.8)  # the key's share of the light on the floor
    assert np.all(d[0] > 0.8 * share), d[0]  # in the shadow, the key is gone
    assert np.all(d[1] < 0.1) and np.all(d[2] < 0.1), (d[1], d[2])  # the lit side, beside the shadow
    assert np.all(d[3] == 0), d[3]


def test_without_a_key_only_the_contact_shadow_darkens_under_the_ball():
    maps = _maps(SceneLight(constant_sh([0.3] * 3), ()))
    assert maps.key_tex is None
    d = _frame_darkening(maps, np.array([[0.02, 0.0, 0.0], [0.5, 0.5, 0.0]]))
    assert np.all(d[0] > 0.2), d[0]  # where the ball touches the floor
    assert np.all(d[1] == 0), d[1]
    # grey: one channel, equal to each of the three
    cfw = cam_from_world_looking_at([1.2, -1.5, 1.4], [0.0, 0.0, 0.0])
    K = np.array([[150.0, 0, 160], [0, 150.0, 120], [0, 0, 1]])
    depth = _depth(K, cfw, 320, 240, True, False)
    three, grey = maps.darkening(depth, K, cfw), maps.darkening(depth, K, cfw, grey=True)
    assert grey.shape == (240, 320, 1) and np.count_nonzero(grey) > 100
    assert all(np.array_equal(three[..., k], grey[..., 0]) for k in range(3))


def test_the_maps_column_arithmetic_equals_numpys_on_arrays():
    """The maps' row-wise helpers and projection give numpy's (N, 3) / (N, 2) results bit for bit, and the
    contact lookup sampled only near its non-zero texels equals the lookup everywhere."""
    from occlusar.composite import shadows

    rng = np.random.default_rng(3)
    a, b = rng.standard_normal((5000, 3)) * 7, rng.standard_normal((5000, 3))
    assert np.array_equal(shadows._dots(a, b), np.sum(a * b, axis=-1))
    assert np.array_equal(shadows._norms(a), np.linalg.norm(a, axis=-1))
    sun = KeyLight("directional", (0.6, 0.0, 0.8), intensity=0.6, size=0.01)
    maps = _maps(SceneLight(constant_sh([0.15] * 3), (sun,)).with_relative())
    X = np.c_[rng.uniform(-0.6, 0.6, (4000, 2)), rng.uniform(-0.01, 0.05, 4000)]
    view = maps.key_view
    Xc = shadows.rigid(X, view.cam_from_world)
    uv = Xc[:, :2] / Xc[:, 2][:, None] * [view.K[0, 0], view.K[1, 1]] + [view.K[0, 2], view.K[1, 2]] - 0.5
    got, z = view.project(X)
    assert np.array_equal(got, uv) and np.array_equal(z, Xc[:, 2])
    uv, z = maps.contact_view.project(X)
    top = shadows._sample(maps.contact_top, uv)
    on_top = (top > 0) & (np.abs(z - top) < 0.05 * maps.object_size)
    everywhere = np.where(on_top, shadows._sample(maps.contact, uv), 0.0).astype(np.float32)
    assert np.count_nonzero(everywhere) > 100  # the points reach the contact shadow
    assert np.array_equal(maps._contact_at(X), everywhere)


def test_the_gpus_factor_is_the_darkening_gamma_encoded():
    """`ArrayRenderer.render_factor` (the darkening drawn by a shader from the maps as float textures) gives
    the CPU's factor, 255 x (1 - darkening) ** (1 / gamma) of `ShadowMaps.darkening` at the floor's pixel
    centres, to a level or two (GL's bilinear weights against OpenCV's), with and without a key light; 255
    where no mesh is drawn."""
    from occlusar.composite.light_pass import _factor_maps
    from occlusar.light.model import GAMMA
    from occlusar.view.gl import ArrayRenderer, depth_mask_primitive

    cfw = cam_from_world_looking_at([1.2, -1.5, 1.4], [0.0, 0.0, 0.0])
    K = np.array([[150.0, 0, 160], [0, 150.0, 120], [0, 0, 1]])
    floor = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
    depth = _depth(K, cfw, 320, 240, True, False)
    depth[np.abs(_floor_xy(K, cfw, 320, 240)).max(-1) > 1.0] = 0  # the quad's extent
    sun = KeyLight("directional", (0.6, 0.0, 0.8), intensity=0.6, size=0.01)
    with ArrayRenderer(320, 240) as r:
        r.add_primitives("floor", [depth_mask_primitive(floor, np.array([[0, 1, 2], [0, 2, 3]]))])
        for light in (
            SceneLight(constant_sh([0.15] * 3), (sun,)).with_relative(),
            SceneLight(constant_sh([0.3] * 3), ()),
        ):
            maps = _maps(light)
            grey = maps.key_tex is None
            gpu = r.render_factor(K, cfw, 320, 240, ["floor"], _factor_maps(maps, r), 0.01, 100.0, grey=grey)
            assert gpu.shape == (240, 320, 1 if grey else 3)
            dark = maps.darkening(depth, K, cfw, grey=grey)
            cpu = np.rint(255.0 * (1.0 - dark) ** (1.0 / GAMMA))
            on = depth > 0
            diff = np.abs(gpu.astype(float) - cpu).max(-1)[on]
            shaded = (cpu < 250).any(-1)[on]
            assert shaded.sum() > 100  # the shadows are in view
            assert np.mean(diff <= 2) > 0.99 and np.mean(diff[shaded] <= 2) > 0.97, (
                np.percentile(diff, [99, 100]),
                shaded.sum(),
            )
            # the rim of the quad aside, nothing is drawn outside it
            off = ~(cv2_dilate(on) > 0)
            assert off.sum() > 1000 and np.all(gpu[off] == 255)


def test_the_contact_shadows_own_factor_program_gives_the_key_programs_factor():
    """Without a key light the factor is drawn by a program without the key map's lookup: the same bytes as
    the key light's program drawing the same contact shadow with a key map that sees nothing (every pixel
    then takes the contact path), by two programs."""
    from dataclasses import replace

    from occlusar.composite.light_pass import _factor_maps
    from occlusar.view.gl import ArrayRenderer, depth_mask_primitive

    cfw = cam_from_world_looking_at([1.2, -1.5, 1.4], [0.0, 0.0, 0.0])
    K = np.array([[150.0, 0, 160], [0, 150.0, 120], [0, 0, 1]])
    floor = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
    with ArrayRenderer(320, 240) as r:
        r.add_primitives("floor", [depth_mask_primitive(floor, np.array([[0, 1, 2], [0, 2, 3]]))])
        contact = _factor_maps(_maps(SceneLight(constant_sh([0.3] * 3), ())), r)
        assert contact.key is None
        blind = replace(contact, key=np.zeros((2, 2, 4), np.float32), key_K=contact.contact_K)
        blind = replace(blind, key_cam_from_world=contact.contact_cam_from_world)
        out = []
        for maps in (contact, blind):
            before = len(r._programs)
            out.append(r.render_factor(K, cfw, 320, 240, ["floor"], maps, 0.01, 100.0))
            assert len(r._programs) == before + 1  # a program each
        assert (out[0] < 250).sum() > 100  # the contact shadow is in view
        assert np.array_equal(out[0], out[1])


def _floor_xy(K, cfw, w, h):
    """World (x, y) (h, w, 2) where each pixel's ray meets the floor z = 0 (inf where it does not)."""
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    wfc = invert(cfw)
    dw, c = d @ wfc[:3, :3].T, wfc[:3, 3]
    t = -c[2] / dw[..., 2]
    p = c + t[..., None] * dw
    return np.where((t > 0)[..., None], p[..., :2], np.inf)


def cv2_dilate(mask: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8))


def test_a_maps_unprojection_is_its_rays_times_the_depth_carried_into_the_world():
    view = MapView(
        np.array([[90.0, 0, 31.5], [0, 95.0, 30.25], [0, 0, 1]]),
        cam_from_world_looking_at([0.4, -1.1, 2.0], [0.0, 0.1, 0.0]),
        64,
        0.1,
        10.0,
    )
    depth = np.random.default_rng(3).uniform(0.5, 3.0, (64, 64)).astype(np.float32)
    depth[5:9, 20:40] = 0
    u, v = np.meshgrid(np.arange(64) + 0.5, np.arange(64) + 0.5)
    d = np.stack([(u - view.K[0, 2]) / view.K[0, 0], (v - view.K[1, 2]) / view.K[1, 1], np.ones_like(u)], -1)
    wfc = invert(view.cam_from_world)
    want = (d * depth[..., None]) @ wfc[:3, :3].T + wfc[:3, 3]
    got = view.unproject(depth)
    assert np.all(np.isnan(got[depth <= 0]))
    assert np.array_equal(got[depth > 0], want[depth > 0])  # the same arithmetic, bit for bit


def test_darkening_fainter_than_a_grey_level_is_not_drawn():
    """The contact shadow's blur and the penumbra fade out through values that leave the gamma-encoded factor
    at 254 / 255 or above: the maps' textures hold none of them (0 or at least `FAINT`), while the shadow and
    its contact shadow are still there, and the frame's darkening is 0 or at least `FAINT` at every pixel."""
    from occlusar.composite.shadows import FAINT
    from occlusar.light.model import GAMMA

    assert np.rint(255 * (1 - FAINT) ** (1 / GAMMA)) == 254 and np.rint(255 * (1 - 1.01 * FAINT) ** (1 / GAMMA)) == 253
    sun = KeyLight("directional", (0.6, 0.0, 0.8), intensity=0.6, size=0.03)
    for light in (SceneLight(constant_sh([0.15] * 3), (sun,)).with_relative(), SceneLight(constant_sh([0.3] * 3), ())):
        maps = _maps(light)
        contact = maps.contact_tex[..., 0]
        assert np.count_nonzero(contact >= FAINT) > 50 and not np.any((contact > 0) & (contact < FAINT))
        assert np.count_nonzero((maps.contact > 0) & (maps.contact < FAINT)) > 50  # what was left out
        if maps.key_tex is not None:
            dark = maps.key_tex[..., :3].max(-1)
            assert np.count_nonzero(dark > 0.5) > 20 and not np.any((dark > 0) & (dark < FAINT))


def _two_balls_maps(light: SceneLight, apart: float) -> ShadowMaps:
    """`_maps` of two balls resting on the floor `apart` along x (the first at BALL)."""
    other = BALL + [apart, 0.0, 0.0]

    def render_depth(view: MapView, names: list[str]) -> np.ndarray:
        K, cfw, s = view.K, view.cam_from_world, view.size
        if "ball" not in names:
            return _depth(K, cfw, s, s, True, False)
        # the second ball: the first one's depth seen from a camera moved by -apart along x
        shift = np.eye(4)
        shift[:3, 3] = [apart, 0.0, 0.0]
        a, b = _depth(K, cfw, s, s, False, True), _depth(K, cfw @ shift, s, s, False, True)
        return np.where((a > 0) & ((b <= 0) | (a < b)), a, b)

    c = [BALL, other]
    hull = np.concatenate([p + R * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) for p in c])
    return ShadowMaps(render_maps(render_depth, ["ball"], ["floor"], hull, light, scene_size=4.0, size=128))


def test_the_reach_is_grouped_by_object_apart():
    """Two balls far apart darken the floor in groups of points each around one ball (each frame renders a
    rectangle around each group); side by side, their shadows touch: one group holds both."""
    sun = KeyLight("directional", (0.0, 0.6, 0.8), intensity=0.6, size=0.02)
    light = SceneLight(constant_sh([0.15] * 3), (sun,)).with_relative()
    groups = _two_balls_maps(light, 1.2).reach_groups()
    # each group around one ball (the key's map and the contact map group apart: each map its own)
    near = [int(np.argmin([abs(np.mean(g[:, 0]) - c) for c in (0.0, 1.2)])) for g in groups]
    assert sorted(set(near)) == [0, 1], [np.mean(g[:, 0]) for g in groups]
    for g, k in zip(groups, near):
        assert np.ptp(g[:, 0]) < 0.6 and np.all(np.abs(g[:, 0] - 1.2 * k) < 0.4) and g[:, 2].max() < 0.05
    assert sum(len(g) for g in groups) <= 4000 + 16
    assert any(g[:, 0].min() < 0.0 and g[:, 0].max() > 0.25 for g in _two_balls_maps(light, 0.25).reach_groups())
