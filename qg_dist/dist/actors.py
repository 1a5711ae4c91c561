"""The Ray-side workers, as plain classes and functions (wrapped with ``ray.remote`` by the executor).

``TileWorker`` owns a fixed set of tiles of one store: it loads them lazily (an LRU of ``cache_tiles``),
renders a tile for every camera of a batch in one go (one load serves every view), and resolves Gaussian
ids of its tiles to positions. Its calls are pure functions of (store, tile, cameras): a retried call on a
restarted actor returns the same partials, so a retry can never double-count.

``composite_view`` folds one view's partials in the given (kd front-to-back) order, fetching one partial at
a time: memory one float64 frame plus one partial.
"""

from __future__ import annotations

import os
import time
from collections import OrderedDict

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.tiles.composite import FrontToBack, TilePartial


class TileWorker:
    def __init__(self, store_url: str, tiles: list[int], *, cache_tiles: int = 2, backend: str = "cpu",
                 device: str | None = None, storage_options: dict | None = None,
                 crash_marker: str | None = None):
        self.store_url = store_url
        # fault injection for tests: the first render call on this worker's first tile creates the file
        # and kills the process (a crash mid-render); the restarted actor finds the file and carries on
        self.crash_marker = crash_marker
        self.tiles = frozenset(int(t) for t in tiles)
        self.cache_tiles = int(cache_tiles)
        self.backend, self.device = backend, device
        self.storage_options = storage_options
        self._store = None
        self._cache: OrderedDict[int, object] = OrderedDict()
        self._ghost_labels: dict = {}  # tile id -> its ghosts' labels (label channels, LabelSets)
        self.n_loads = self.n_renders = 0
        self.load_s = self.render_s = 0.0  # seconds spent loading tiles / rendering them
        self.peak_private = 0  # bytes: the largest private RSS seen during a render call (memory.py)

    @property
    def store(self):
        if self._store is None:
            from qg_dist.store.reader import open_store

            self._store = open_store(self.store_url, storage_options=self.storage_options)
        return self._store

    def _tile(self, t: int):
        if t not in self.tiles:
            raise ValueError(f"tile {t} is not owned by this actor")
        tile = self._cache.get(t)
        if tile is None:
            t0 = time.perf_counter()
            tile = self.store.load_tile(t)
            self.load_s += time.perf_counter() - t0
            self.n_loads += 1
            self._cache[t] = tile
            while len(self._cache) > self.cache_tiles:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(t)
        return tile

    def render(self, t: int, cams: list[Camera], label_sets=None):
        """Partials (TilePartial | None) of tile ``t`` for each camera of ``cams``: one load, every view.
        Returned as separate objects (the caller asks for ``num_returns=len(cams)``). ``label_sets``
        (qg_dist.segment.annotations.LabelSets): label channels blended in the same pass."""
        from qg_dist.dist.memory import PeakSampler
        from qg_dist.tiles.tile_render import render_tile

        with PeakSampler() as mem:
            tile = self._tile(int(t))
            if self.crash_marker and int(t) == min(self.tiles) and not os.path.exists(self.crash_marker):
                open(self.crash_marker, "w").close()
                os._exit(1)
            feats = None if label_sets is None else label_sets.of_tile(self.store, tile, self._ghost_labels)
            out = []
            t0 = time.perf_counter()
            for cam in cams:
                out.append(render_tile(tile, cam, backend=self.backend, device=self.device, features=feats))
                self.n_renders += 1
            self.render_s += time.perf_counter() - t0
        self.peak_private = max(self.peak_private, mem.peak)
        return out[0] if len(out) == 1 else tuple(out)

    def positions(self, ids: np.ndarray) -> np.ndarray:
        """Centres [n, 3] float32 of Gaussians ``ids`` [n] (all in this actor's tiles)."""
        ids = np.asarray(ids, np.int64)
        owner, _ = self.store.locate(ids)
        stray = set(np.unique(owner).tolist()) - self.tiles
        if stray:
            raise ValueError(f"ids of tiles {sorted(stray)[:5]} are not owned by this actor")
        return self.store.positions_of(ids)

    def info(self) -> dict:
        import ray

        from qg_dist.dist.memory import peak_rss_bytes

        return {"pid": os.getpid(), "node": ray.get_runtime_context().get_node_id(), "tiles": sorted(self.tiles),
                "loads": self.n_loads, "renders": self.n_renders, "load_s": self.load_s, "render_s": self.render_s,
                "peak_private_bytes": self.peak_private,
                "peak_rss_bytes": peak_rss_bytes()}


def composite_view(height: int, width: int, refs: list):
    """(rgb [H, W, 3] float32, max_id [H, W] int64, max_weight [H, W] float32, feature [H, W, S] | None,
    alpha [H, W] | None) of the partials ``refs`` (ObjectRefs of TilePartial | None, front to back), black
    background: what ``render_store`` gives (feature and alpha when the partials carry label channels)."""
    import ray

    from qg_dist.render.types import RenderResult

    acc = FrontToBack(height, width)
    for ref in refs:  # one partial in memory at a time
        tp: TilePartial | None = ray.get(ref)
        acc.add(tp)
        del tp
    r = RenderResult.from_partial(acc.result())
    if r.feature is None:
        return r.rgb, r.max_id, r.max_weight, None, None
    return r.rgb, r.max_id, r.max_weight, r.feature, r.alpha
