"""The light of a scene: an ambient (9 SH coefficients per channel) plus key lights; shading and its file.

Units: linear RGB radiance as the photos record it (sRGB decoded, `to_linear`), normalised to the photos'
reference exposure; a white Lambertian surface with normal n shows `sh_eval(sh, n)` under the ambient, plus
per key light `intensity * colour * max(0, n . l) * visibility` (a point light's `intensity` holds at the
scene centre, `reference_distance` from it, falling off with the squared distance). World frame, z up.

`WS/light.json` (and `truth/light.json` of a generated scene)::

    {"version": 1, "ambient": {"sh": 9 x [r, g, b], "basis": ..., "mean": [r, g, b]},
     "keys": [{"kind": "directional" | "point", "direction": [x, y, z] (unit, towards the light),
               "position": [x, y, z] | null, "reference_distance": m | null, "colour": [r, g, b] (max 1),
               "intensity": float, "relative_to_ambient": float, "size": angular radius (rad), "confidence": 0..1}],
     "albedo_scale": how the absolute level was fixed, "stats": {...}}
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..atomic import write_json
from ..errors import InputError
from .sh import N_COEFFS, constant_sh, sh_eval

GAMMA = 2.2
"""Photos and frames are decoded to linear radiance as value ** GAMMA (an approximation of sRGB)."""
SPECULAR = (0.06, 24.0)
"""The virtual objects' modest Blinn-Phong highlight: strength (of the key light's white radiance) and exponent."""


def to_linear(rgb8: np.ndarray) -> np.ndarray:
    """uint8 (or 0-255 float) sRGB-ish values -> float32 linear 0-1."""
    return (np.asarray(rgb8, np.float32) / 255.0) ** GAMMA


def to_srgb8(linear: np.ndarray) -> np.ndarray:
    """float linear 0-1 -> uint8 (clipped)."""
    return np.clip(255.0 * np.clip(linear, 0, None) ** (1 / GAMMA) + 0.5, 0, 255).astype(np.uint8)


def luminance(linear: np.ndarray) -> np.ndarray:
    """Rec. 709 relative luminance (...,) of linear RGB (..., 3)."""
    return np.asarray(linear, np.float64) @ np.array([0.2126, 0.7152, 0.0722])


@dataclass(frozen=True)
class KeyLight:
    """One key light: directional (sun) or point (lamp); direction (3,) unit, towards the light."""

    kind: str
    direction: tuple
    colour: tuple = (1.0, 1.0, 1.0)
    intensity: float = 1.0
    position: tuple | None = None
    reference_distance: float | None = None
    size: float = 0.01
    confidence: float = 1.0
    relative_to_ambient: float = 0.0

    def towards(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) unit vectors from points (N, 3) towards the light."""
        if self.kind == "point":
            d = np.asarray(self.position, np.float64) - points
            return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        return np.broadcast_to(np.asarray(self.direction, np.float64), np.shape(points)).copy()

    def falloff(self, points: np.ndarray) -> np.ndarray:
        """(N,) intensity factor at points (N, 3): 1 for a directional light, (d_ref / d)^2 for a point."""
        if self.kind != "point":
            return np.ones(len(points))
        d2 = np.sum((np.asarray(self.position, np.float64) - points) ** 2, axis=1)
        return self.reference_distance**2 / np.maximum(d2, 1e-6)

    def radiance(self) -> np.ndarray:
        """(3,) linear radiance a white surface facing the light shows (at the reference distance)."""
        return self.intensity * np.asarray(self.colour, np.float64)


@dataclass(frozen=True)
class SceneLight:
    """Ambient SH (9, 3) plus key lights; `stats` says how it was found."""

    sh: np.ndarray
    keys: tuple = ()
    albedo_scale: str = ""
    stats: dict = field(default_factory=dict)

    @property
    def ambient_mean(self) -> np.ndarray:
        """(3,) the ambient's mean white-surface radiance (its constant term)."""
        return np.asarray(self.sh, np.float64)[0] * 0.282095

    def with_relative(self) -> SceneLight:
        """Copy with each key's relative_to_ambient filled in (key luminance / ambient luminance)."""
        amb = max(float(luminance(self.ambient_mean)), 1e-9)
        keys = tuple(replace(k, relative_to_ambient=round(float(luminance(k.radiance())) / amb, 4)) for k in self.keys)
        return replace(self, keys=keys)


def headlight() -> SceneLight:
    """No estimate: a uniform ambient of 0.45 (the compositor's fixed headlight does the rest)."""
    return SceneLight(constant_sh([0.45] * 3), (), "none", {"source": "headlight"})


def shade(
    albedo: np.ndarray,
    normals: np.ndarray,
    points: np.ndarray,
    light: SceneLight,
    visibility: np.ndarray | None = None,
    view_dirs: np.ndarray | None = None,
    specular: tuple[float, float] | None = None,
) -> np.ndarray:
    """Linear radiance (N, 3) of Lambertian points: albedo (N, 3) linear, unit normals (N, 3), points (N, 3)
    world frame; visibility (N, K) of each key light (default 1). With `view_dirs` (N, 3, unit, towards the
    camera) and `specular` = (strength, exponent), a Blinn-Phong highlight of each key is added."""
    n = np.asarray(normals, np.float64)
    out = np.asarray(albedo, np.float64) * sh_eval(light.sh, n)
    for j, key in enumerate(light.keys):
        ld = key.towards(points)
        lit = key.falloff(points) if visibility is None else key.falloff(points) * visibility[:, j]
        cos = np.clip(np.sum(n * ld, axis=1), 0, None)
        out = out + albedo * (cos * lit)[:, None] * key.radiance()[None]
        if view_dirs is not None and specular is not None:
            h = ld + view_dirs
            h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-9)
            s = specular[0] * np.clip(np.sum(n * h, axis=1), 0, None) ** specular[1] * (cos > 0) * lit
            out = out + s[:, None] * key.radiance()[None]
    return out


def to_dict(light: SceneLight) -> dict:
    """The light.json object (module doc)."""
    light = light.with_relative()
    return {
        "version": 1,
        "ambient": {
            "sh": np.round(np.asarray(light.sh), 6).tolist(),
            "basis": "real SH order 2 (Y00, Y1-1, Y10, Y11, Y2-2, Y2-1, Y20, Y21, Y22) of the linear "
            "radiance of a white Lambertian surface (irradiance / pi), world frame, z up",
            "mean": np.round(light.ambient_mean, 6).tolist(),
        },
        "keys": [{k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(key).items()} for key in light.keys],
        "albedo_scale": light.albedo_scale,
        "stats": light.stats,
    }


def write_light(path: str | Path, light: SceneLight) -> None:
    """Write light.json atomically."""
    write_json(path, to_dict(light))


def _vec(v, n: int, what: str, src: str) -> tuple:
    try:
        a = np.asarray(v, np.float64).reshape(-1)
    except (TypeError, ValueError, OverflowError):
        a = np.zeros(0)
    if a.size != n or not np.all(np.isfinite(a)):
        raise InputError(f"light file {src}: {what} must be {n} numbers")
    return tuple(float(x) for x in a)


def _num(v, what: str, src: str) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError, OverflowError):
        x = float("nan")
    if not np.isfinite(x):
        raise InputError(f"light file {src}: {what} must be a finite number")
    return x


def from_dict(d: dict, src: str = "light.json") -> SceneLight:
    """A SceneLight from a light.json object; InputError naming the first bad field."""
    if not isinstance(d, dict) or not isinstance(d.get("ambient"), dict) or "sh" not in d["ambient"]:
        raise InputError(f"light file {src}: no ambient.sh (not an occlusar light.json)")
    sh = np.asarray(_vec(d["ambient"]["sh"], N_COEFFS * 3, "ambient.sh (9 x 3)", src)).reshape(N_COEFFS, 3)
    if not isinstance(d.get("keys") or [], list) or not isinstance(d.get("stats") or {}, dict):
        raise InputError(f"light file {src}: keys must be a list and stats an object")
    keys = []
    for i, k in enumerate(d.get("keys") or []):
        if not isinstance(k, dict) or k.get("kind") not in ("directional", "point"):
            raise InputError(f"light file {src}: keys[{i}].kind must be directional or point")
        direction = np.asarray(_vec(k.get("direction"), 3, f"keys[{i}].direction", src))
        if np.linalg.norm(direction) < 1e-9:
            raise InputError(f"light file {src}: keys[{i}].direction is zero")
        point = k["kind"] == "point"
        pos = _vec(k.get("position"), 3, f"keys[{i}].position", src) if point else None
        ref = _num(k.get("reference_distance") or 0.0, f"keys[{i}].reference_distance", src) if point else None
        if point and not ref > 0:
            raise InputError(f"light file {src}: keys[{i}].reference_distance must be positive")
        keys.append(
            KeyLight(
                k["kind"],
                tuple(direction / np.linalg.norm(direction)),
                _vec(k.get("colour", (1, 1, 1)), 3, f"keys[{i}].colour", src),
                _num(k.get("intensity", 1.0), f"keys[{i}].intensity", src),
                pos,
                ref,
                _num(k.get("size", 0.01), f"keys[{i}].size", src),
                _num(k.get("confidence", 1.0), f"keys[{i}].confidence", src),
                _num(k.get("relative_to_ambient", 0.0), f"keys[{i}].relative_to_ambient", src),
            )
        )
    return SceneLight(sh, tuple(keys), str(d.get("albedo_scale", "")), dict(d.get("stats") or {}))


def read_light(path: str | Path) -> SceneLight:
    """Read a light.json; InputError (one line) when it is missing, not JSON or malformed."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except OSError as e:
        raise InputError(f"cannot read light file {path}: {e.strerror or e}") from e
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"light file {path} is not JSON: {' '.join(str(e).split())}") from e
    return from_dict(d, str(path))


def parse_direction(text: str) -> np.ndarray:
    """'x,y,z' (towards the light, world frame) -> unit (3,); InputError on bad text or a zero vector."""
    try:
        v = np.array([float(x) for x in str(text).split(",")])
    except ValueError:
        v = np.zeros(0)
    if v.size != 3 or not np.all(np.isfinite(v)) or np.abs(v).max() < 1e-9:
        raise InputError(f"--light-dir must be three numbers x,y,z towards the light, not all zero; got {text!r}")
    v = v / np.abs(v).max()  # the norm of 1e154-sized values overflows
    return v / np.linalg.norm(v)
