"""The compiled depth normals equal the NumPy expression they replaced, bit for bit; the depth files' writer
gives np.load the same arrays as np.savez_compressed."""

import numpy as np

from occlusar.dense.depth import write_npz
from occlusar.dense.normals import depth_normals


def numpy_normals(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """The NumPy version (as the depth stage computed normals before the compiled pass)."""
    h, w = depth.shape
    d = np.where(depth > 0, depth, np.nan).astype(np.float32)
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    P = np.stack([(uu - K[0, 2]) / K[0, 0] * d, (vv - K[1, 2]) / K[1, 1] * d, d], -1)
    du = np.zeros_like(P)
    dv = np.zeros_like(P)
    du[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dv[1:-1] = P[2:] - P[:-2]
    n = np.cross(dv, du)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / norm
    flip = np.sum(n * P, -1) > 0
    n[flip] *= -1
    n[~np.isfinite(n).all(-1)] = 0
    return n.astype(np.float32)


def test_compiled_normals_equal_the_numpy_expression_bit_for_bit():
    rng = np.random.default_rng(3)
    h, w = 61, 83
    yy, xx = np.mgrid[0:h, 0:w]
    depth = (2.0 + 0.01 * xx + 0.02 * yy + 0.05 * np.sin(xx / 3.0) * np.cos(yy / 5.0)).astype(np.float32)
    depth[rng.random((h, w)) < 0.04] = np.nan  # unknown pixels, both spellings
    depth[rng.random((h, w)) < 0.02] = 0
    depth[20:30, 40:50] += 1.5  # a depth jump
    K = np.array([[70.3, 0, 41.2], [0, 69.8, 29.7], [0, 0, 1]])
    got, ref = depth_normals(depth, K), numpy_normals(depth, K)
    assert got.dtype == np.float32 and got.shape == (h, w, 3)
    assert (np.abs(got).sum(-1) > 0).mean() > 0.5  # most pixels have a normal
    assert np.array_equal(got.view(np.uint32), ref.view(np.uint32))


def test_depth_files_read_back_as_written(tmp_path):
    arrays = {
        "depth": np.arange(12, dtype=np.float32).reshape(3, 4),
        "normals": np.ones((3, 4, 3), np.float16),
        "key": np.array("abc"),
    }
    write_npz(tmp_path / "a.npz", arrays)
    np.savez_compressed(tmp_path / "b.npz", **arrays)
    with np.load(tmp_path / "a.npz") as a, np.load(tmp_path / "b.npz") as b:
        assert a.files == b.files == ["depth", "normals", "key"]
        for k in a.files:
            assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k])
