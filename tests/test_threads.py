"""util/threads.py: the per-instance map of category queries, and the caches it shares between threads."""

import threading
import time

import numpy as np
import pytest

from qg_dist.util.lru import LRU, SubsetMemo
from qg_dist.util.threads import thread_map


def test_thread_map_keeps_the_items_order_and_runs_the_costliest_first():
    started = []
    lock = threading.Lock()

    def work(x):
        with lock:
            started.append(x)
        time.sleep(0.01 * (x % 3))
        return x * x

    items = list(range(12))
    assert thread_map(work, items, cost=lambda x: x, threads=2) == [x * x for x in items]
    assert started[:2] == [11, 10]  # submitted by decreasing cost
    assert thread_map(work, [], threads=2) == []
    assert thread_map(work, [3], threads=4) == [9]


def test_thread_map_raises_the_first_failure_in_item_order():
    def work(x):
        if x in (2, 5):
            raise ValueError(f"bad {x}")
        return x

    with pytest.raises(ValueError, match="bad 2"):
        thread_map(work, range(8), threads=2)


def test_lru_and_memo_shared_by_threads_stay_within_budget_and_answer_right():
    lru = LRU(40 * 8 * 100)  # 40 arrays of 100 float64
    memo = SubsetMemo(1 << 20)
    errors = []

    def worker(seed):
        rng = np.random.default_rng(seed)
        for _ in range(300):
            k = int(rng.integers(0, 80))
            v = lru.get(k, lambda: np.full(100, float(k)))
            if v[0] != k:
                errors.append(("lru", k, v[0]))
            uniq = np.unique(rng.integers(0, 1000, 50))
            memo.put(uniq, uniq * 2.0)
            sub = uniq[::3]
            hit = memo.get(sub)
            if hit is not None and not np.array_equal(hit[0], sub * 2.0):  # ids and arrays from one put
                errors.append(("memo", sub[:3]))

    threads = [threading.Thread(target=worker, args=(s,)) for s in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert lru.bytes <= lru.budget and lru.bytes == sum(v.nbytes for v, _ in lru._items.values())
