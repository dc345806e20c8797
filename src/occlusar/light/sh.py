"""Real spherical harmonics of order 2 (9 coefficients): the ambient light as a function of the normal.

`sh_basis(normals) -> (N, 9)` evaluates Y_00, Y_1-1, Y_10, Y_11, Y_2-2, Y_2-1, Y_20, Y_21, Y_22 (the
usual real, orthonormal basis, e.g. Ramamoorthi & Hanrahan 2001) at unit normals (N, 3), world frame.
The coefficients in a light estimate are those of the *irradiance* divided by pi, i.e. of the linear
radiance a white Lambertian surface with that normal shows under the ambient light: shading an albedo
`a` needs no further convolution, `radiance = a * sh_basis(n) @ sh` with `sh` (9, 3) per RGB channel.
"""

from __future__ import annotations

import numpy as np

N_COEFFS = 9
Y00 = 0.282095
"""Y_00: a constant ambient `c` (white surface radiance) has sh[0] = c / Y00."""


def sh_basis(normals: np.ndarray) -> np.ndarray:
    """(N, 9) float64 basis values at unit normals (N, 3)."""
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    return np.stack(
        [
            np.full_like(x, Y00),
            0.488603 * y,
            0.488603 * z,
            0.488603 * x,
            1.092548 * x * y,
            1.092548 * y * z,
            0.315392 * (3 * z * z - 1),
            1.092548 * x * z,
            0.546274 * (x * x - y * y),
        ],
        axis=1,
    )


def sh_eval(sh: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(N, 3) ambient radiance of a white surface at unit normals (N, 3) for coefficients sh (9, 3)."""
    B = sh_basis(normals)
    c = np.asarray(sh, np.float64).reshape(N_COEFFS, -1)
    out = B[:, :1] * c[0]
    for k in range(1, N_COEFFS):  # element-wise: a threaded BLAS product is slower on a busy machine
        if np.any(c[k]):
            out = out + B[:, k : k + 1] * c[k]
    return out


def constant_sh(rgb) -> np.ndarray:
    """(9, 3) coefficients of a uniform ambient of white-surface radiance `rgb` (3,)."""
    sh = np.zeros((N_COEFFS, 3))
    sh[0] = np.asarray(rgb, np.float64) / Y00
    return sh


def gradient_sh(bottom, top, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(9, 3) coefficients of an ambient linear in n . up: `bottom` (3,) facing down, `top` facing up."""
    bottom, top = np.asarray(bottom, np.float64), np.asarray(top, np.float64)
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    sh = constant_sh((bottom + top) / 2)
    for k, a in zip((3, 1, 2), up):  # Y_11 ~ x, Y_1-1 ~ y, Y_10 ~ z
        sh[k] = a * (top - bottom) / 2 / 0.488603
    return sh


def fit_sh(
    normals: np.ndarray, values: np.ndarray, weights: np.ndarray | None = None, ridge: float = 1e-3
) -> np.ndarray:
    """Least-squares SH coefficients (9, C) with sh_basis(normals) @ sh ~ values (N, C).

    A small ridge keeps the coefficients of directions the normals do not cover (e.g. no surface facing
    down) near zero instead of arbitrary; `weights` (N,) weigh the rows.
    """
    B = sh_basis(normals)
    v = np.asarray(values, np.float64).reshape(len(B), -1)
    w = np.ones(len(B)) if weights is None else np.asarray(weights, np.float64)
    Bw = B * w[:, None]
    A = Bw.T @ B + ridge * max(float(w.sum()), 1.0) * np.eye(N_COEFFS)
    return np.linalg.solve(A, Bw.T @ v)
