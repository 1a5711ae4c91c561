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
