"""The scene's light (`WS/light.json`, `occlusar.light.model`) in the units of Blender and glTF.

A light.json is in linear radiance of the photos: a white Lambertian surface with normal n shows
`sh_eval(sh, n)` under the ambient, plus `intensity x colour x cos` per key light (a lamp's at its
reference distance, falling off with the squared distance). Measured in Blender 3.4's Cycles (a white
diffuse plane facing the light, the tests render it again): a sun of strength S (W/m^2) shows S / pi; a point
lamp of power P (W) at distance d shows P / (4 pi^2 d^2); a uniform world of colour c shows c. So

- a sun: strength = pi x intensity, angle (its angular diameter) = 2 x size;
- a lamp: power = 4 pi^2 x intensity x reference_distance^2, radius = size (metres);
- the world: the environment radiance L(w) = a + 1.5 b . w per channel for an ambient a + b . n (the SH's
  order 0 and 1: a Lambertian surface integrates the order-1 term of its environment by 2/3), clipped at
  0; the order-2 coefficients are 0 in an estimate and left out.

glTF (KHR_lights_punctual) has no absolute scale either: a directional light's `intensity` is pi x the
key's white-surface radiance (a white Lambertian surface facing it shows intensity / pi, as lux would
give), a point light's is pi x radiance x reference_distance^2 (candela: the same at that distance); the
ambient, which the extension cannot hold, goes in the scene's `extras`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..light.model import SceneLight, read_light
from ..light.sh import Y00

LIGHT_AUTO, LIGHT_NONE = "auto", "none"
SH1 = 0.488603
"""The order-1 SH basis constant: Y_1m(n) = SH1 x (y, z, x)."""


def resolve_export_light(spec: str | Path | None, ws_light: Path) -> tuple[SceneLight | None, str]:
    """(light or None, where from) for `--light` auto (the workspace's light.json when there is one), none,
    or a light.json file (InputError, one line, when unreadable or malformed)."""
    if spec is None or str(spec) == LIGHT_NONE:
        return None, LIGHT_NONE
    if str(spec) == LIGHT_AUTO:
        if not Path(ws_light).is_file():
            return None, "none (the workspace has no light.json: run the light stage)"
        return read_light(ws_light), str(ws_light)
    if not Path(spec).is_file():
        raise InputError(f"light file {spec} does not exist (give auto, none or a light.json)")
    return read_light(spec), str(spec)


def ambient_linear(light: SceneLight) -> tuple[np.ndarray, np.ndarray]:
    """(a (3,), b (3, 3)): the ambient's white-surface radiance a + b @ n per channel (rows of b: r, g, b;
    columns x, y, z), from the SH's order 0 and 1."""
    sh = np.asarray(light.sh, np.float64)
    a = sh[0] * Y00
    b = np.stack([sh[3], sh[1], sh[2]], axis=1) * SH1  # Y_11 ~ x, Y_1-1 ~ y, Y_10 ~ z
    return a, b


def blender_light(light: SceneLight, centre) -> dict:
    """What the Blender script builds: {"world": {"constant": (3,), "gradient": 3 x (3,)}, "lamps": [...]},
    each lamp {"name", "type" SUN | POINT, "energy", "colour", "direction" (towards the light),
    "location", "angle" (a sun's, rad) | "radius" (a lamp's, m)}. `centre` (3,): where a sun is put (its
    position does not matter to Blender)."""
    a, b = ambient_linear(light)
    lamps = []
    for i, key in enumerate(light.keys):
        name = f"occlusar_key_{i}"
        d = np.asarray(key.direction, np.float64)
        lamp = {"name": name, "colour": [float(c) for c in key.colour], "direction": d.tolist()}
        if key.kind == "point":
            lamp.update(
                type="POINT",
                energy=float(4 * np.pi**2 * key.intensity * key.reference_distance**2),
                location=[float(v) for v in key.position],
                radius=float(key.size),
            )
        else:
            lamp.update(
                type="SUN",
                energy=float(np.pi * key.intensity),
                location=(np.asarray(centre, np.float64) + 3.0 * d).tolist(),
                angle=float(2 * key.size),
            )
        lamps.append(lamp)
    return {"world": {"constant": a.tolist(), "gradient": (1.5 * b).tolist()}, "lamps": lamps}


def gltf_lights(light: SceneLight) -> list[dict]:
    """KHR_lights_punctual entries with their node placement in the scene frame (z up):
    [{"light": {type, name, color, intensity}, "direction" (3,) towards the light, "position" (3,) | None}]."""
    out = []
    for i, key in enumerate(light.keys):
        entry = {"name": f"occlusar_key_{i}", "color": [float(c) for c in key.colour]}
        if key.kind == "point":
            entry.update(type="point", intensity=float(np.pi * key.intensity * key.reference_distance**2))
            pos = [float(v) for v in key.position]
        else:
            entry.update(type="directional", intensity=float(np.pi * key.intensity))
            pos = None
        out.append({"light": entry, "direction": [float(v) for v in key.direction], "position": pos})
    return out


def rotation_towards(direction) -> np.ndarray:
    """(3, 3) rotation whose +z column is the unit `direction`: a light node shining along its -z (glTF's and
    Blender's convention) shines away from `direction`, i.e. `direction` points towards the light."""
    z = np.asarray(direction, np.float64)
    z = z / np.linalg.norm(z)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def ambient_extras(light: SceneLight, source: str) -> dict:
    """The glTF scene's `extras` for the ambient (which KHR_lights_punctual cannot hold)."""
    a, b = ambient_linear(light)
    return {
        "occlusar_light": {
            "source": source,
            "ambient_sh": np.round(np.asarray(light.sh), 6).tolist(),
            "ambient_mean": np.round(a, 6).tolist(),
            "ambient_gradient_xyz": np.round(b, 6).tolist(),
            "units": "linear radiance of a white Lambertian surface, scene frame (z up)",
        }
    }
