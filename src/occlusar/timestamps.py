"""Pairing samples of two streams by their timestamps (s): colour and depth frames, estimates and ground truth.

`associate` pairs one-to-one (as TUM's associate.py); `nearest_in_time` gives every query the nearest
reference sample (one sample may serve several queries).
"""

from __future__ import annotations

import numpy as np


def associate(t_a: np.ndarray, t_b: np.ndarray, max_dt: float = 0.02) -> list[tuple[int, int]]:
    """One-to-one pairs (i, j) with |t_a[i] - t_b[j]| <= max_dt, closest first, sorted by i (TUM's associate.py)."""
    t_a, t_b = np.asarray(t_a, float).ravel(), np.asarray(t_b, float).ravel()
    if len(t_a) == 0 or len(t_b) == 0:
        return []
    diff = np.abs(t_a[:, None] - t_b[None, :])
    ii, jj = np.nonzero(diff <= max_dt)
    order = np.argsort(diff[ii, jj], kind="stable")
    used_a, used_b, pairs = set(), set(), []
    for k in order:
        i, j = int(ii[k]), int(jj[k])
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def nearest_in_time(t_query: np.ndarray, t_ref: np.ndarray, max_dt: float = 0.02) -> np.ndarray:
    """(N,) int: for each query time the index of the nearest reference time within max_dt, else -1.

    Unlike `associate`, a reference sample may serve several queries (a pose looked up per frame).
    """
    tq, tr = np.asarray(t_query, float).ravel(), np.asarray(t_ref, float).ravel()
    out = np.full(len(tq), -1, int)
    if len(tq) == 0 or len(tr) == 0:
        return out
    order = np.argsort(tr, kind="stable")
    ts = tr[order]
    k = np.clip(np.searchsorted(ts, tq), 1, max(len(ts) - 1, 1)) if len(ts) > 1 else np.zeros(len(tq), int)
    if len(ts) > 1:
        k = np.where(np.abs(tq - ts[k - 1]) <= np.abs(ts[k] - tq), k - 1, k)
    ok = np.abs(ts[k] - tq) <= max_dt
    out[ok] = order[k[ok]]
    return out
