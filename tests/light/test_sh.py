"""SH basis and fit: orthonormality, an exact fit of a known ambient, the gradient helper."""

import numpy as np

from occlusar.light.sh import constant_sh, fit_sh, gradient_sh, sh_basis, sh_eval


def _sphere(n, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_basis_is_orthonormal_over_the_sphere():
    B = sh_basis(_sphere(200_000))
    gram = B.T @ B * (4 * np.pi / len(B))
    assert np.allclose(gram, np.eye(9), atol=0.02)


def test_fit_recovers_nine_coefficients_per_channel():
    rng = np.random.default_rng(1)
    true = rng.normal(size=(9, 3))
    n = _sphere(5000, 2)
    values = sh_eval(true, n) + rng.normal(0, 1e-3, (len(n), 3))
    est = fit_sh(n, values, ridge=1e-8)
    assert np.allclose(est, true, atol=5e-3)


def test_constant_and_gradient_helpers_evaluate_as_described():
    assert np.allclose(sh_eval(constant_sh([0.2, 0.3, 0.4]), _sphere(10)), [0.2, 0.3, 0.4])
    sh = gradient_sh([0.1] * 3, [0.5] * 3)
    up, down, side = sh_eval(sh, np.array([[0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0]]))
    assert np.allclose(up, 0.5) and np.allclose(down, 0.1) and np.allclose(side, 0.3)
