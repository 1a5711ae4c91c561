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

from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numba as nb


def workers() -> int:
    """Threads for independent items: numba's thread count (NUMBA_NUM_THREADS, or the cores this process
    may use), the one knob for both."""
    return max(1, int(nb.get_num_threads()))


def thread_map(fn: Callable[[Any], Any], items: Iterable, *, cost: Callable[[Any], float] | None = None,
               threads: int | None = None) -> list:
    """``[fn(x) for x in items]``, the items run on up to ``threads`` (default ``workers()``) threads,
    submitted in decreasing ``cost``. An exception from ``fn`` is raised here (the first in item order)."""
    items = list(items)
    n = min(len(items), workers() if threads is None else max(1, int(threads)))
    if n <= 1:
        return [fn(x) for x in items]
    order = sorted(range(len(items)), key=lambda i: -cost(items[i])) if cost is not None else range(len(items))
    with ThreadPoolExecutor(n, thread_name_prefix="qg-reduce") as ex:
        futures = {i: ex.submit(fn, items[i]) for i in order}
        return [futures[i].result() for i in range(len(items))]
