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


def test_no_threads_where_numba_layer_is_not_threadsafe(monkeypatch):
    import numba as nb

    from qg_dist.util import threads

    monkeypatch.setattr(nb.config, "THREADING_LAYER", "workqueue")
    assert not threads.threadsafe_layer() and threads.workers() == 1
    seen = set()
    assert thread_map(lambda x: seen.add(__import__("threading").get_ident()) or x, range(6), threads=2) == list(range(6))
    assert len(seen) == 1  # all on the calling thread
    monkeypatch.setattr(nb.config, "THREADING_LAYER", "omp")
    assert threads.threadsafe_layer()


def test_a_category_query_runs_under_the_workqueue_layer(tmp_path):
    """numba's workqueue layer aborts the process when two threads launch parallel kernels at once: under it
    the reducer's items run one after another (a real process, the layer numba takes without TBB or OpenMP)."""
    import os
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from qg_dist.query.cluster import multi_stage_all\n"
        "from qg_dist.query.positions import ArrayPositions\n"
        "from qg_dist.util.threads import thread_map, workers\n"
        "import numba\n"
        "rng = np.random.default_rng(0)\n"
        "pts = np.concatenate([rng.normal(c, 0.3, (3000, 3)) for c in range(4)]).astype(np.float32)\n"
        "src = ArrayPositions(np.ascontiguousarray(np.tile(pts, (100, 1))))\n"
        "out = multi_stage_all(pts.astype(np.float64))\n"
        "boxes = thread_map(lambda k: len(src.in_box((k - 1.0,) * 3, (k + 1.0,) * 3)), list(range(40)))\n"
        "assert len(out) >= 2 and all(b > 0 for b in boxes[:4])\n"
        "print('layer', numba.threading_layer(), 'workers', workers())\n"
    )
    env = dict(os.environ, NUMBA_THREADING_LAYER="workqueue")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "layer workqueue workers 1" in r.stdout
