"""`np.median` of a 1-D array to the bit, without importing numpy.ma.

numpy 2's median checks its result for NaN through `np.ma.isMaskedArray`, so its first call in a process
imports numpy.ma (about 0.1 s of CPU holding the GIL). The tracker takes a median while it is built and at
every pose it solves, so that import would sit on the way to a composite's first frame.
"""

from __future__ import annotations

import numpy as np


def median(x) -> np.generic:
    """`np.median(x)` of a 1-D array `x` (N,), N >= 1, without NaN: the same operations (one partition at
    numpy's own kth, then `np.mean` of the middle one or two values), so the same value and type. Anything
    else (empty, NaN, more dimensions) is np.median's own."""
    a = np.asarray(x)
    n = a.size
    if a.ndim != 1 or n == 0:
        return np.median(a)
    inexact = np.issubdtype(a.dtype, np.inexact) or a.dtype.kind in "Mm"
    h = n // 2
    kth = [h - 1, h] if n % 2 == 0 else [h]
    if inexact:
        kth.append(-1)  # numpy's NaN check: a NaN sorts last
    part = np.partition(a, kth)
    if inexact and np.isnan(part[-1]):
        return np.median(a)
    return np.mean(part[h - 1 : h + 1] if n % 2 == 0 else part[h : h + 1], axis=0)
