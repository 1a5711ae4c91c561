"""The one bounded cache of the package, and the memo of a query's last id set.

    lru = LRU(64 << 20)                                  # budget in bytes; values sized by ``nbytes_of``
    block = lru.get(key, lambda: read_block(key))        # loaded once, then served until evicted
    lru.peek(key)                                        # the value if held (no load, no reordering)

Everything that keeps loaded data around goes through ``LRU``: the tile cache of a store (tiles and their
render memo, centres, labels), the chunks of a store's id index, a tile actor's loaded tiles. A value
larger than the whole budget is returned and not kept. ``SubsetMemo`` answers lookups of any subset of the
last id set it was given (a query looks up all its candidates first, then subsets of them). Both may be
shared by threads (a category query's instances run side by side, util/threads.py): the LRU's bookkeeping
is under a lock (a load runs outside it: two threads missing the same key may both load it), and the memo
swaps its ids and arrays as one value.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any

import numpy as np


def nbytes_of(value: Any) -> int:
    """Bytes held by a value: ``nbytes`` of an array, the sum over a tuple/list, ``value.nbytes`` else."""
    if isinstance(value, (tuple, list)):
        return sum(nbytes_of(v) for v in value)
    if value is None:
        return 0
    return int(value.nbytes)


class LRU:
    """Least-recently-used values bounded by their total size in bytes (``size(value)``, default
    ``nbytes_of``). ``budget_bytes=0`` keeps nothing. Counters ``hits`` / ``misses`` for reports."""

    def __init__(self, budget_bytes: int, *, size: Callable[[Any], int] = nbytes_of):
        self.budget = int(budget_bytes)
        self.size = size
        self._items: OrderedDict[Hashable, tuple[Any, int]] = OrderedDict()
        self.bytes = 0
        self.hits = self.misses = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._items

    def peek(self, key: Hashable) -> Any:
        hit = self._items.get(key)
        return None if hit is None else hit[0]

    def get(self, key: Hashable, load: Callable[[], Any]) -> Any:
        with self._lock:
            hit = self._items.get(key)
            if hit is not None:
                self._items.move_to_end(key)
                self.hits += 1
                return hit[0]
            self.misses += 1
        value = load()
        self.put(key, value)
        return value

    def put(self, key: Hashable, value: Any) -> None:
        n = self.size(value)
        with self._lock:
            old = self._items.pop(key, None)
            if old is not None:
                self.bytes -= old[1]
            if n > self.budget:
                return
            while self._items and self.bytes + n > self.budget:  # evict first: the budget always holds
                _, (_, s) = self._items.popitem(last=False)
                self.bytes -= s
            self._items[key] = (value, n)
            self.bytes += n

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self.bytes = 0


class SubsetMemo:
    """The arrays computed for the last set of ids, answering later lookups of any subset of those ids.

        memo.put(uniq, a, b)        # uniq sorted unique ids; a, b: one row per id
        memo.get(ids)               # (a[k], b[k]) for ids (any order, repeats) all in uniq, else None
    """

    def __init__(self, budget_bytes: int):
        self.budget = int(budget_bytes)
        self._held: tuple[np.ndarray, tuple[np.ndarray, ...]] | None = None  # (uniq, arrays): one value

    def put(self, uniq: np.ndarray, *arrays: np.ndarray) -> None:
        if 0 < len(uniq) and uniq.nbytes + sum(a.nbytes for a in arrays) <= self.budget:
            self._held = (uniq, arrays)

    def get(self, ids: np.ndarray) -> tuple[np.ndarray, ...] | None:
        held = self._held
        if held is None or len(ids) == 0:
            return None
        uniq, arrays = held
        k = np.minimum(np.searchsorted(uniq, ids), len(uniq) - 1)
        if not np.array_equal(uniq[k], ids):
            return None
        return tuple(a[k] for a in arrays)
