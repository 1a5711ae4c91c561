"""Stable argsort of non-negative integer keys by LSD radix sort (numba): the grids of the clustering.

    order = stable_argsort(keys)        # = np.argsort(keys, kind="stable"), keys >= 0 (int64)

DBSCAN and the k-NN scale bucket 10^5-10^6 points by cell key on every pass (a category query runs ~35
passes); numpy's stable sort of int64 is a timsort, O(n log n) with a branch per comparison. Cell keys fit
in few bits (the grid's cell count), so a radix sort over 11-bit digits is 2-3 linear passes. Keys past
``RADIX_MAX_BITS`` bits, and short inputs, go to numpy (the reference it is tested against).

    grouped, bounds = group_by_key(keys, values, k)   # values with key g: grouped[bounds[g]:bounds[g + 1]]

A category query splits every view's Gaussians by the instance they belong to (a dozen keys, -1 for none):
one counting pass instead of a sort per view (``group_by_key_reference``: numpy's stable argsort).
"""

from __future__ import annotations

import numba as nb
import numpy as np

DIGIT = 11  # bits per pass: 2048 buckets, a histogram that stays in L1
RADIX_MIN = 1 << 12  # shorter inputs: numpy's sort is as fast
RADIX_MAX_BITS = 44  # four passes at most


@nb.njit(cache=True, nogil=True)
def _radix_argsort(keys, passes):
    n = keys.shape[0]
    order = np.arange(n)
    tmp = np.empty(n, np.int64)
    buckets = 1 << DIGIT
    mask = buckets - 1
    count = np.empty(buckets + 1, np.int64)
    for p in range(passes):
        shift = p * DIGIT
        count[:] = 0
        for i in range(n):
            count[((keys[i] >> shift) & mask) + 1] += 1
        for b in range(buckets):
            count[b + 1] += count[b]
        for i in range(n):  # in the current order: equal digits keep it (stable)
            j = order[i]
            d = (keys[j] >> shift) & mask
            tmp[count[d]] = j
            count[d] += 1
        order, tmp = tmp, order
    return order


def stable_argsort(keys: np.ndarray) -> np.ndarray:
    """int64 [n]: the stable sorting permutation of non-negative integer ``keys`` (np.argsort(kind="stable"))."""
    k = np.asarray(keys)
    if k.ndim != 1 or len(k) < RADIX_MIN or k.dtype.kind not in "iu":
        return np.argsort(k, kind="stable")
    lo, hi = int(k.min()), int(k.max())
    bits = max(hi.bit_length(), 1)
    if lo < 0 or bits > RADIX_MAX_BITS:
        return np.argsort(k, kind="stable")
    return _radix_argsort(np.ascontiguousarray(k, np.int64), (bits + DIGIT - 1) // DIGIT)


@nb.njit(cache=True, nogil=True)
def _group_by_key(keys, values, k):
    count = np.zeros(k + 1, np.int64)
    for i in range(keys.shape[0]):
        if keys[i] >= 0:
            count[keys[i] + 1] += 1
    for g in range(k):
        count[g + 1] += count[g]
    out = np.empty(count[k], values.dtype)
    pos = count[:k].copy()
    for i in range(keys.shape[0]):  # in input order: each group keeps it (stable)
        g = keys[i]
        if g >= 0:
            out[pos[g]] = values[i]
            pos[g] += 1
    return out, count


def group_by_key(keys: np.ndarray, values: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(grouped, bounds [k + 1]): the ``values`` whose key is g (0 <= g < k) are
    ``grouped[bounds[g]:bounds[g + 1]]``, in their input order; keys < 0 are dropped. Keys must be < k."""
    keys = np.ascontiguousarray(keys, np.int64)
    values = np.ascontiguousarray(values)
    if keys.shape != values.shape or keys.ndim != 1:
        raise ValueError(f"keys {keys.shape} and values {values.shape} must be one [n] each")
    if len(keys) and int(keys.max()) >= k:
        raise ValueError(f"a key {int(keys.max())} is not below k = {k}")
    return _group_by_key(keys, values, int(k))


def group_by_key_reference(keys: np.ndarray, values: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``group_by_key`` by numpy's stable argsort: the reference."""
    keys, values = np.asarray(keys, np.int64), np.asarray(values)
    keep = np.flatnonzero(keys >= 0)
    order = keep[np.argsort(keys[keep], kind="stable")]
    return values[order], np.searchsorted(keys[order], np.arange(k + 1)).astype(np.int64)
