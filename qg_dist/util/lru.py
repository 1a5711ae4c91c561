"""A small LRU of numpy arrays bounded in bytes, for lookups that hit the same few blocks again and again.

    lru = ByteLRU(64 << 20)
    block = lru.get(key, lambda: read_block(key))   # loaded once, then served until evicted
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Hashable

import numpy as np


class ByteLRU:
    def __init__(self, budget_bytes: int):
        self.budget = int(budget_bytes)
        self._items: OrderedDict[Hashable, np.ndarray] = OrderedDict()
        self.bytes = 0

    def get(self, key: Hashable, load: Callable[[], np.ndarray]) -> np.ndarray:
        hit = self._items.get(key)
        if hit is not None:
            self._items.move_to_end(key)
            return hit
        arr = load()
        self._items[key] = arr
        self.bytes += arr.nbytes
        while self.bytes > self.budget and len(self._items) > 1:  # the newest entry always stays
            _, old = self._items.popitem(last=False)
            self.bytes -= old.nbytes
        return arr


class SubsetMemo:
    """The arrays computed for the last set of ids, answering later lookups of any subset of those ids:
    a query looks up all its candidates first (fusion), then subsets of them (clustering, completion,
    outputs).

        memo.put(uniq, a, b)        # uniq sorted unique ids; a, b: one row per id
        memo.get(ids)               # (a[k], b[k]) for ids (any order, repeats) all in uniq, else None
    """

    def __init__(self, budget_bytes: int):
        self.budget = int(budget_bytes)
        self._ids: np.ndarray | None = None
        self._arrays: tuple[np.ndarray, ...] = ()

    def put(self, uniq: np.ndarray, *arrays: np.ndarray) -> None:
        if 0 < len(uniq) and uniq.nbytes + sum(a.nbytes for a in arrays) <= self.budget:
            self._ids, self._arrays = uniq, arrays

    def get(self, ids: np.ndarray) -> tuple[np.ndarray, ...] | None:
        if self._ids is None or len(ids) == 0:
            return None
        k = np.minimum(np.searchsorted(self._ids, ids), len(self._ids) - 1)
        if not np.array_equal(self._ids[k], ids):
            return None
        return tuple(a[k] for a in self._arrays)
