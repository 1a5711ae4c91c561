"""The reducer stage on Ray: one task per query folds its per-view candidates into 3D instances.

    for text, result in reduce_on_ray(store_url, texts, cands, totals, cfg.query, cfg.ray):
        ...                                   # in completion order; at most max_in_flight tasks pending

Each task runs ``reduce_query`` (purity, temporal fusion, multi-stage clustering, completion) with the
store's positions read by the task itself (StorePositions: only the tiles its candidates and their region
touch, kept in an LRU of ``ray.reducer_cache_mb``), so the driver never ships positions. The per-view
totals (query-independent) go into the object store once and every task reads them by reference; a task's
own argument is the sparse candidates of its query (the Gaussians its masks hit and the masks,
bit-packed). Tasks are pure: a retry gives the same result.
"""

from __future__ import annotations

from qg_dist.config import QueryConfig, RayConfig
from qg_dist.distributed.budget import reducer_memory
from qg_dist.distributed.memory import PeakSampler
from qg_dist.query.candidates import ViewCandidates
from qg_dist.query.pipeline import reduce_query
from qg_dist.store.positions import StorePositions
from qg_dist.store.reader import open_store


def _reduce_task(store_url: str, storage_options, text: str, totals: dict, sparse: list, cfg: QueryConfig,
                 cache_bytes: int, multi: bool, timings: dict):
    with PeakSampler() as mem:
        store = open_store(store_url, storage_options=storage_options)
        cands = [ViewCandidates(i, ids, cnt, bits, shape, totals[i], nids, ncnt, w, cam, band)
                 for i, ids, cnt, bits, shape, nids, ncnt, w, cam, band in sparse]
        res = reduce_query(StorePositions(store, cache_bytes=cache_bytes), text, cands, cfg, multi=multi,
                           timings=timings)
    return text, res, mem.peak


def reduce_on_ray(store_url: str, texts: list[str], cands: dict, totals: dict, cfg: QueryConfig,
                  ray_cfg: RayConfig, *, multi: bool = False, timings: dict | None = None,
                  storage_options=None, peak_rss: dict | None = None):
    """Yield (text, QueryResult) for each of ``texts`` as its reducer task finishes (``peak_rss``, when
    given, collects each query's reducer peak private RSS in bytes, qg_dist/distributed/memory.py).

    ``cands``: ViewCandidates per (text, view index); ``totals``: ViewTotals per view index."""
    import ray

    task = ray.remote(_reduce_task).options(num_cpus=1, memory=reducer_memory(ray_cfg), max_retries=3)
    totals_ref = ray.put(totals)
    views = sorted(totals)
    limit = int(ray_cfg.max_in_flight or max(2, 2 * int(ray.available_resources().get("CPU", 1))))
    cache_bytes = int(ray_cfg.reducer_cache_mb * (1 << 20))
    pending = []
    for text in texts:
        sparse = [(i, c.in_ids, c.in_count, c.mask_bits, c.shape, c.near_ids, c.near_count, c.against, c.camera,
                   c.band)
                  for i in views for c in [cands[(text, i)]]]
        pending.append(task.remote(store_url, storage_options, text, totals_ref, sparse, cfg, cache_bytes,
                                   multi, timings or {}))
        while len(pending) >= limit:
            done, pending = ray.wait(pending, num_returns=1)
            yield _unpack(ray.get(done[0]), peak_rss)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        yield _unpack(ray.get(done[0]), peak_rss)


def _unpack(out, peak_rss):
    text, res, rss = out
    if peak_rss is not None:
        peak_rss[text] = rss
    return text, res
