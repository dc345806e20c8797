"""numba's set-up in `occlusar fuse` without importing scipy.linalg, and scipy.linalg still whole afterwards."""

import subprocess
import sys

SCRIPT = """
import sys
from occlusar.rgbd.blas_preload import preload_cython_blas
assert preload_cython_blas()
from occlusar.rgbd.tsdf import TSDFVolume
TSDFVolume()  # the first compiled call: numba's set-up and its BLAS check
assert "scipy.linalg" not in sys.modules, "numba's BLAS check imported scipy.linalg"
import numpy as np
import scipy.linalg
from scipy.linalg import cython_blas
assert scipy.linalg.cython_blas is cython_blas is sys.modules["scipy.linalg.cython_blas"]
assert np.allclose(scipy.linalg.solve(np.diag([2.0, 4.0]), np.ones(2)), [0.5, 0.25])
assert not preload_cython_blas()  # loaded already: nothing to do
print("ok")
"""


def test_numba_starts_without_scipy_linalg():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "ok"
