"""The scene mesh's finiteness check looks at the vertices its faces use, without importing numpy.ma (np.unique
does: ~0.1 CPU s holding the GIL on the way to the first frame)."""

import subprocess
import sys

import numpy as np

from occlusar.composite.occluder import _used_finite


def test_only_the_vertices_faces_use_must_be_finite():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [np.inf, 0, 0]], np.float32)
    f = np.array([[0, 1, 2]])
    assert _used_finite(v, f)  # vertex 3 is not used
    assert not _used_finite(v, np.array([[0, 1, 3]]))
    v[1, 2] = np.nan
    assert not _used_finite(v, f)


def test_the_check_does_not_import_numpy_ma():
    code = (
        "import sys, numpy as np\n"
        "from occlusar.composite.occluder import _used_finite\n"
        "before = 'numpy.ma' in sys.modules\n"
        "_used_finite(np.zeros((4, 3)), np.array([[0, 1, 2], [1, 2, 3]]))\n"
        "print(before, 'numpy.ma' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[1] == out[0], out  # not imported by the check (whatever an import before it did)
