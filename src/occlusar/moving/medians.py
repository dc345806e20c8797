"""The median along an array's last axis by one partition: np.median's values without its general machinery.

The moving pass takes medians of small arrays many times a frame (the exposure fit's residuals, a contact's
points, a blob's depths), where np.median's axis handling and NaN checks cost more than the partition itself.
"""

from __future__ import annotations

import numpy as np


def median_last(x: np.ndarray) -> np.ndarray:
    """np.median(x, axis=-1) of a float array without NaN whose last axis is not empty: the middle value, or the
    mean of the middle two in the array's own arithmetic. x: (..., N); returns (...) (0-d for a 1-D x). The
    partition runs along contiguous memory when x is C-contiguous (pass a (C, N) copy, not an (N, C) array's
    transpose view)."""
    n = x.shape[-1]
    k = n // 2
    if n % 2:
        return np.partition(x, k, axis=-1)[..., k]
    part = np.partition(x, [k - 1, k], axis=-1)
    return (part[..., k - 1] + part[..., k]) / 2
