"""track.median.median equals np.median to the bit (value and type) and does not import numpy.ma."""

import subprocess
import sys

import numpy as np

from occlusar.track.median import median


def test_median_equals_numpys_to_the_bit():
    rng = np.random.default_rng(3)
    cases = 0
    for dtype in (np.float32, np.float64, np.int64):
        for n in (1, 2, 3, 4, 5, 10, 11, 64, 337, 1000):
            for ties in (False, True):
                x = rng.normal(0, 10, n) if not ties else rng.integers(-3, 3, n).astype(float)
                x = x.astype(dtype)
                got, want = median(x), np.median(x)
                assert type(got) is type(want) and got.dtype == want.dtype
                assert np.asarray(got).tobytes() == np.asarray(want).tobytes(), (dtype, n)
                cases += 1
    assert cases == 60
    assert np.isnan(median(np.array([1.0, np.nan, 2.0])))
    assert median([2.0, 1.0]) == 1.5


def test_median_does_not_import_numpy_ma():
    code = (
        "import sys, numpy as np\n"
        "from occlusar.track.median import median\n"
        "median(np.arange(7.0)); median(np.arange(8, dtype=np.float32))\n"
        "assert 'numpy.ma' not in sys.modules\n"
        "np.median(np.arange(7.0))\n"
        "assert 'numpy.ma' in sys.modules\n"  # the check itself can fail: np.median does import it
    )
    subprocess.run([sys.executable, "-c", code], check=True)
