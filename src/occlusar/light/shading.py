"""The light as the compositor's shader takes it: GLSL defines of a SceneLight (world frame).

`ShaderLight(light)` is what `view.offscreen.Renderer.render_rgba(lambert=...)` accepts for world-frame
lighting: the 9 SH coefficients per channel, the first key light (direction or position and reference
distance, radiance), the modest highlight `model.SPECULAR` and the gamma. Its defines are compile-time
constants, so one program serves a whole run (the light does not change between frames); they are
computed once (the renderer asks for them on every program request, thousands of times a run).
"""

from __future__ import annotations

import numpy as np

from .model import GAMMA, SPECULAR, SceneLight


def _vec3(v) -> str:
    a = np.asarray(v, np.float64).reshape(3)
    return "vec3({:.6f}, {:.6f}, {:.6f})".format(*a)


class ShaderLight:
    """A SceneLight for the shader; `keys` beyond the first are not drawn (the estimate gives one)."""

    def __init__(self, light: SceneLight, specular: tuple[float, float] = SPECULAR):
        self.light, self.specular = light, specular
        self._defines = self._compute_defines()  # the light is frozen: its defines never change
        self.defines_key = tuple(sorted(self._defines.items()))
        """The defines as a hashable, sorted tuple (what selects the shader program)."""

    def shader_defines(self) -> dict[str, str]:
        """The GLSL defines (name -> value text); a new dict each call (the caller may change it)."""
        return dict(self._defines)

    def _compute_defines(self) -> dict[str, str]:
        sh = np.asarray(self.light.sh, np.float64)
        d = {f"OCCLUSAR_SH{k}": _vec3(sh[k]) for k in range(9)}
        d["OCCLUSAR_GAMMA"] = f"{GAMMA:.4f}"
        if self.light.keys:
            k = self.light.keys[0]
            d["OCCLUSAR_KEY_RADIANCE"] = _vec3(k.radiance())
            d["OCCLUSAR_SPECULAR"] = f"{self.specular[0]:.6f}"
            d["OCCLUSAR_SHININESS"] = f"{self.specular[1]:.4f}"
            if k.kind == "point":
                d["OCCLUSAR_KEY_POSITION"] = _vec3(k.position)
                d["OCCLUSAR_KEY_REFERENCE"] = f"{k.reference_distance:.6f}"
            else:
                d["OCCLUSAR_KEY_DIRECTION"] = _vec3(np.asarray(k.direction) / np.linalg.norm(k.direction))
        return d

    def __eq__(self, other) -> bool:
        return isinstance(other, ShaderLight) and self.defines_key == other.defines_key

    def __hash__(self) -> int:
        return hash(self.defines_key)
