"""Independent work items on threads: the per-instance stages of a category query.

    out = thread_map(fn, items, cost=len)      # [fn(x) for x in items], on up to ``workers()`` threads

The reducer's kernels are numba (``nogil``) and numpy, which release the GIL, so the instances of a category
query (eleven buildings of 20k-50k Gaussians each) run side by side on the cores the machine gives; the
numba kernels' own ``prange`` loops use the same cores, and the threads fill what they leave serial (the
union-find of DBSCAN, qhull, the glue between kernels). Items go out largest ``cost`` first (the longest
job does not start last); results come back in the items' order, so the answer does not depend on the
thread count. A thread pool per call: a map inside another map cannot starve.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numba as nb


def workers() -> int:
    """Threads for independent items: numba's thread count (NUMBA_NUM_THREADS, or the cores this process
    may use), the one knob for both; 1 where numba's threading layer is not thread-safe (below)."""
    if not threadsafe_layer():
        return 1
    return max(1, int(nb.get_num_threads()))


# numba's "default" order: the first of these that loads, else workqueue (numba docs, threading layers)
_SAFE_POOLS = ("numba.np.ufunc.tbbpool", "numba.np.ufunc.omppool")


@functools.lru_cache(maxsize=None)
def _pool_loads(module: str) -> bool:
    try:
        importlib.import_module(module)
        return True
    except (ImportError, OSError):
        return False


def threadsafe_layer() -> bool:
    """Whether the threading layer numba will use lets several Python threads launch parallel kernels at
    once. Its ``workqueue`` layer does not: concurrent launches abort the process ("Concurrent access has
    been detected"). That is the layer numba falls back to where neither TBB nor an OpenMP runtime loads (a
    macOS laptop without libomp, say): there the items run one after another, each kernel still on every
    core."""
    layer = str(nb.config.THREADING_LAYER).lower()
    if layer in ("tbb", "omp", "threadsafe"):
        return True
    if layer == "workqueue":
        return False
    if layer == "safe":  # TBB only
        return _pool_loads(_SAFE_POOLS[0])
    return any(_pool_loads(m) for m in _SAFE_POOLS)  # "default", "forksafe"


def thread_map(fn: Callable[[Any], Any], items: Iterable, *, cost: Callable[[Any], float] | None = None,
               threads: int | None = None) -> list:
    """``[fn(x) for x in items]``, the items run on up to ``threads`` (default ``workers()``) threads,
    submitted in decreasing ``cost``. An exception from ``fn`` is raised here (the first in item order)."""
    items = list(items)
    n = workers() if threads is None else max(1, int(threads))
    if not threadsafe_layer():  # an explicit thread count too: workqueue aborts on concurrent launches
        n = 1
    n = min(len(items), n)
    if n <= 1:
        return [fn(x) for x in items]
    order = sorted(range(len(items)), key=lambda i: -cost(items[i])) if cost is not None else range(len(items))
    with ThreadPoolExecutor(n, thread_name_prefix="qg-reduce") as ex:
        futures = {i: ex.submit(fn, items[i]) for i in order}
        return [futures[i].result() for i in range(len(items))]
