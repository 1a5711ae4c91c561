"""Membership in a sorted id set by binary search.

``np.isin(a, b)`` sorts (or hashes) both arrays on every call: O((m + k) log(m + k)) for m queries into a set
of k. When ``b`` is already sorted and unique — a view's visible Gaussians, a core's ids — binary search
costs O(m log k) and touches nothing of ``b`` but the probed entries: ~100x less for a few thousand ids
against a view's 10^5 visible Gaussians (what the consistency stage asks once per view and per query).
"""

from __future__ import annotations

import numpy as np


def in_sorted(values: np.ndarray, sorted_set: np.ndarray) -> np.ndarray:
    """bool [m]: which of ``values`` occur in ``sorted_set`` (sorted ascending, unique); equal to
    ``np.isin(values, sorted_set)``."""
    values = np.asarray(values)
    if len(sorted_set) == 0 or len(values) == 0:
        return np.zeros(values.shape, bool)
    pos = np.searchsorted(sorted_set, values)
    np.minimum(pos, len(sorted_set) - 1, out=pos)
    return sorted_set[pos] == values
