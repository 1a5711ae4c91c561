"""Reductions of narrow [n, d] arrays (points and voxel keys: d = 3), a column at a time.

    lo, hi = col_bounds(pts)     # = pts.min(axis=0), pts.max(axis=0): the same values and dtype
    c = col_mean(pts)            # = pts.mean(axis=0), bit for bit (float64)
    ok = rows_all(pts >= lo)     # = np.all(pts >= lo, axis=1)
    r = row_norm(pts - c)        # = np.linalg.norm(pts - c, axis=1), bit for bit (float64)

numpy (2.x) reduces an [n, 3] C-ordered array one row at a time, a ufunc inner loop of length 3 per row:
for 3 x 10^5 points ~10 ms for a minimum along axis 0, ~5 ms for a sum along it or for ``all`` or a norm
along axis 1, where a column at a time takes 0.5-1 ms. The reducer asks for such reductions of tens of
thousands of points dozens of times per query (each DBSCAN and k-NN grid, each completion hull, each
fusion step), ~0.1-0.15 s of a category query. The answers are numpy's to the bit: a minimum, a maximum
and a conjunction are exact in any order; numpy sums a C-ordered array along axis 0 one row after another
and the three terms of a row left to right, and so do ``col_mean`` and ``row_norm`` (tests/test_narrow.py
compares them with numpy on arrays of many sizes and scales). NaN propagates as in numpy; an empty array
raises numpy's ValueError where numpy does.
"""

from __future__ import annotations

import numba as nb
import numpy as np


def _columns(x, reduce) -> np.ndarray:
    a = np.asarray(x)
    if a.ndim != 2 or a.shape[0] == 0:
        return reduce(a, axis=0)  # numpy's own answer (and error: a zero-size array has no minimum)
    return np.array([reduce(a[:, j]) for j in range(a.shape[1])], dtype=a.dtype)


def col_min(x) -> np.ndarray:
    """= ``np.asarray(x).min(axis=0)``."""
    return _columns(x, np.min)


def col_max(x) -> np.ndarray:
    """= ``np.asarray(x).max(axis=0)``."""
    return _columns(x, np.max)


def col_bounds(x) -> tuple[np.ndarray, np.ndarray]:
    """(``col_min(x)``, ``col_max(x)``)."""
    return col_min(x), col_max(x)


def col_ptp(x) -> np.ndarray:
    """= ``np.ptp(x, axis=0)``."""
    lo, hi = col_bounds(x)
    return hi - lo


@nb.njit(cache=True, nogil=True)
def _row_sums(a):
    acc = a[0].copy()
    for i in range(1, a.shape[0]):  # one row after another, as numpy's reduction along axis 0
        for j in range(a.shape[1]):
            acc[j] += a[i, j]
    return acc


def col_mean(x) -> np.ndarray:
    """= ``np.asarray(x).mean(axis=0)`` (float64 [n, d] with n >= 1 in a kernel, anything else by numpy)."""
    a = np.asarray(x)
    if a.dtype != np.float64 or a.ndim != 2 or a.shape[0] == 0:
        return a.mean(axis=0)
    return _row_sums(np.ascontiguousarray(a)) / a.shape[0]


def rows_all(b) -> np.ndarray:
    """= ``np.all(b, axis=1)`` for a 2-D array."""
    a = np.asarray(b)
    if a.ndim != 2 or a.shape[1] == 0:
        return np.all(a, axis=1)
    out = a[:, 0].astype(bool, copy=True)
    for j in range(1, a.shape[1]):
        out &= a[:, j].astype(bool, copy=False)
    return out


def row_norm(x) -> np.ndarray:
    """= ``np.linalg.norm(x, axis=1)`` for a real 2-D array: the squares summed left to right, as numpy sums
    rows of fewer than 8 terms (longer ones it sums pairwise: those rows go to numpy)."""
    a = np.asarray(x)
    if a.ndim != 2 or not 0 < a.shape[1] < 8 or not np.issubdtype(a.dtype, np.floating):
        return np.linalg.norm(a, axis=1)
    s = a[:, 0] * a[:, 0]
    for j in range(1, a.shape[1]):
        s += a[:, j] * a[:, j]
    return np.sqrt(s)
