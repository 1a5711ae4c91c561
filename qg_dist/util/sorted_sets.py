"""Set operations on Gaussian ids: membership by binary search, and dense tables where the ids allow.

``np.isin(a, b)`` sorts (or hashes) both arrays on every call: O((m + k) log(m + k)) for m queries into a set
of k. When ``b`` is already sorted and unique — a view's visible Gaussians, a core's ids — binary search
costs O(m log k) and touches nothing of ``b`` but the probed entries: ~100x less for a few thousand ids
against a view's 10^5 visible Gaussians (what the consistency stage asks once per view and per query).

Ids are non-negative (input vertex order), so a set can also be a table indexed by id: O(top) memory for
the largest id ``top``, then O(1) per lookup with no sort at all. ``union_sorted`` and ``IdTable`` use one
when ``top`` is at most ``DENSE_FACTOR`` times the entries involved: a query's candidates over 10^2 views of
a 10^6 scene are millions of entries against a 1 MB table, while a few thousand ids of a 10^8 store keep the
sparse path (a merge of sorted runs, never a hash), and so does any scene beyond ``DENSE_MAX`` ids, whose
tables would cost the driver memory its tile budget does not allow for. Either way the answer is the same
sorted array.
"""

from __future__ import annotations

import numba as nb
import numpy as np

DENSE_FACTOR = 8  # a dense table when the largest id + 1 <= this many times the entries ...
DENSE_MAX = 1 << 22  # ... and at most this many ids: a table's memory stays bounded (the merge of votes holds
# three float64 accumulators: 100 MB at this cap), so a query on a 10^7-10^8 store keeps the sparse paths


def dense_fits(top: int, entries: int) -> bool:
    """Whether a table over ids 0..top is worth it for ``entries`` ids (module docstring)."""
    return top + 1 <= min(DENSE_FACTOR * entries, DENSE_MAX)


def sorted_unique(a: np.ndarray) -> np.ndarray:
    """``np.unique(a)`` as int64, returning ``a`` itself when it is already strictly increasing (one O(n)
    check instead of a sort: the stages hand each other sorted sets)."""
    a = np.asarray(a, np.int64)
    a = a if a.ndim == 1 else a.ravel()
    if len(a) < 2 or bool(np.all(a[1:] > a[:-1])):
        return a
    return np.unique(a)


def in_sorted(values: np.ndarray, sorted_set: np.ndarray) -> np.ndarray:
    """bool [m]: which of ``values`` occur in ``sorted_set`` (sorted ascending, unique); equal to
    ``np.isin(values, sorted_set)``. Integer ids go through ``_member``: each value's search starts where the
    last one ended when the values increase (the stages hand each other sorted sets), galloping forward, so
    m sorted values into k cost O(m log(k / m)) rather than O(m log k) (~3x faster on a category query's
    consistency and scoring); other values by numpy's binary search."""
    values, sorted_set = np.asarray(values), np.asarray(sorted_set)
    if values.ndim == 1 and _fits_int64(values.dtype) and _fits_int64(sorted_set.dtype):
        return _member(np.ascontiguousarray(values, np.int64), np.ascontiguousarray(sorted_set, np.int64))
    return in_sorted_reference(values, sorted_set)


def _fits_int64(dtype: np.dtype) -> bool:
    """Integers int64 holds exactly: every signed kind, unsigned up to 32 bits."""
    return dtype.kind == "i" or (dtype.kind == "u" and dtype.itemsize < 8)


def in_sorted_reference(values: np.ndarray, sorted_set: np.ndarray) -> np.ndarray:
    """``in_sorted`` by numpy's binary search, one per value: the reference of ``_member``."""
    values = np.asarray(values)
    if len(sorted_set) == 0 or len(values) == 0:
        return np.zeros(values.shape, bool)
    pos = np.searchsorted(sorted_set, values)
    np.minimum(pos, len(sorted_set) - 1, out=pos)
    return sorted_set[pos] == values


@nb.njit(cache=True, nogil=True)
def _member(values, s):
    """in_sorted for int64 values into the sorted unique int64 s: a galloping search from the last answer
    while the values do not decrease, a fresh one where they do."""
    n = s.shape[0]
    out = np.zeros(values.shape[0], np.bool_)
    lo = 0  # every s[j] with j < lo is < the current value
    for i in range(values.shape[0]):
        v = values[i]
        if i > 0 and v < values[i - 1]:
            lo = 0
        if lo < n and s[lo] < v:
            step = 1
            hi = lo + 1
            while hi < n and s[hi] < v:  # gallop: s[hi] < v, so everything up to hi is too
                lo = hi + 1
                step *= 2
                hi = lo + step - 1
            if hi > n:
                hi = n
            # the first index >= v lies in [lo, hi] (hi == n: past the end)
            while lo < hi:
                mid = (lo + hi) // 2
                if s[mid] < v:
                    lo = mid + 1
                else:
                    hi = mid
        out[i] = lo < n and s[lo] == v
    return out


def union_sorted(arrays: list[np.ndarray]) -> np.ndarray:
    """Sorted unique int64 union of arrays of non-negative ids; equal to ``np.unique(np.concatenate(arrays))``.
    A flag per id up to the largest when that is dense enough (``dense_fits``), else sort the concatenation."""
    parts = [np.asarray(a, np.int64).ravel() for a in arrays]
    parts = [a for a in parts if len(a)]
    if not parts:
        return np.empty(0, np.int64)
    entries = sum(len(a) for a in parts)
    top = max(int(a.max()) for a in parts)
    if len(parts) == 1:
        return sorted_unique(parts[0])
    if min(int(a.min()) for a in parts) < 0 or not dense_fits(top, entries):
        # timsort finds the sorted runs (the usual input) and merges them; then drop repeats
        out = np.sort(np.concatenate(parts), kind="stable")
        keep = np.ones(len(out), bool)
        keep[1:] = out[1:] != out[:-1]
        return out[keep]
    flag = np.zeros(top + 1, bool)
    for a in parts:
        flag[a] = True
    return np.flatnonzero(flag)


class IdTable:
    """A fixed set of non-negative ids (or disjoint groups of them) for many lookups.

    ``IdTable(ids)``: membership; ``IdTable.of_groups([g0, g1, ...])``: which group each id is in (groups
    disjoint). Dense (a table indexed by id, ``dense_fits``) or sparse (one sorted array, binary search);
    ``lookup`` gives the same answer either way: the group index, -1 for an id in no group."""

    def __init__(self, ids: np.ndarray, expected_lookups: int = 0):
        self._build([np.asarray(ids, np.int64).ravel()], expected_lookups)

    @classmethod
    def of_groups(cls, groups: list[np.ndarray], expected_lookups: int = 0) -> "IdTable":
        t = cls.__new__(cls)
        t._build([np.asarray(g, np.int64).ravel() for g in groups], expected_lookups)
        return t

    @classmethod
    def numbering(cls, sorted_ids: np.ndarray, expected_lookups: int = 0) -> "IdTable":
        """Each of ``sorted_ids`` (sorted, unique) its own group, numbered by position: ``lookup`` gives an
        id's index in the array (-1 when absent), = ``np.searchsorted`` where the id is present."""
        ids = np.asarray(sorted_ids, np.int64).ravel()
        t = cls.__new__(cls)
        t._build_numbered(ids, expected_lookups)
        return t

    def _build_numbered(self, ids: np.ndarray, expected_lookups: int) -> None:
        if len(ids) and ids[0] < 0:
            raise ValueError("ids must be non-negative")
        if len(ids) > 1 and not np.all(ids[1:] > ids[:-1]):
            raise ValueError("numbering needs sorted, unique ids")
        self._store(ids, np.arange(len(ids), dtype=np.int32), expected_lookups)

    def _build(self, groups: list[np.ndarray], expected_lookups: int) -> None:
        ids = np.concatenate(groups) if groups else np.empty(0, np.int64)
        label = np.repeat(np.arange(len(groups), dtype=np.int32), [len(g) for g in groups])
        if len(ids) and ids.min() < 0:
            raise ValueError("ids must be non-negative")
        order = np.argsort(ids, kind="stable")
        ids, label = ids[order], label[order]
        if len(ids) > 1 and np.any((ids[1:] == ids[:-1]) & (label[1:] != label[:-1])):
            raise ValueError("groups overlap: an id is in two of them")
        keep = np.ones(len(ids), bool)
        keep[1:] = ids[1:] != ids[:-1]
        self._store(ids[keep], label[keep], expected_lookups)

    def _store(self, ids: np.ndarray, labels: np.ndarray, expected_lookups: int) -> None:
        """ids sorted, unique, non-negative; labels [len(ids)] int32: a table by id, or the sorted pair."""
        self.top = int(ids[-1]) if len(ids) else -1
        self.dense = dense_fits(self.top, len(ids) + expected_lookups)
        if self.dense:
            self.table = np.full(self.top + 2, -1, np.int32)  # the last entry: every id beyond top
            self.table[ids] = labels
        else:
            self.ids, self.labels = ids, labels

    def lookup(self, values: np.ndarray) -> np.ndarray:
        """int32 [m]: the group of each of ``values`` (0 for a plain set), -1 where it is in none."""
        v = np.asarray(values, np.int64)
        if self.dense:
            return self.table[np.clip(v, -1, self.top + 1)]  # -1 reads the last entry too: in none
        if len(self.ids) == 0:
            return np.full(v.shape, -1, np.int32)
        pos = np.minimum(np.searchsorted(self.ids, v), len(self.ids) - 1)
        return np.where(self.ids[pos] == v, self.labels[pos], -1).astype(np.int32)

    def contains(self, values: np.ndarray) -> np.ndarray:
        """bool [m]: which of ``values`` are in the set (in any group)."""
        return self.lookup(values) >= 0
