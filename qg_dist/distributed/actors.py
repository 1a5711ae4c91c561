"""The Ray-side workers, as plain classes and functions (wrapped with ``ray.remote`` by the executor).

``TileWorker`` owns a fixed set of tiles of one store: it loads them lazily (an LRU of ``cache_tiles``
tiles), and renders a tile for every camera of a batch in one go (one load serves every view), carrying
the channels of a spec (label sets: their rows' labels, ghosts' labels looked up from their owners) when
asked. Its calls are pure functions of (store, tile, cameras, spec): a retried call on a restarted actor
returns the same partials, so a retry can never double-count.

``composite_view`` folds one view's partials in the given (kd front-to-back) order, fetching one partial at
a time (memory: one float64 frame plus one partial), and returns the image and max-weight map and/or the
channels' coverage masks, bit-packed: the floats of the channels never leave the task.
"""

from __future__ import annotations

import os
import time

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.distributed.faults import crash_once_if_asked
from qg_dist.distributed.memory import PeakSampler, peak_rss_bytes
from qg_dist.render.channels import ChannelSpec, coverage_masks
from qg_dist.render.types import RenderResult
from qg_dist.sortlast.composite import FrontToBack, TilePartial
from qg_dist.sortlast.drawn_blocks import BlockRecorder
from qg_dist.sortlast.render import render_tile, window_tile
from qg_dist.sources.store import tile_channel_rows
from qg_dist.store.reader import open_store
from qg_dist.util.lru import LRU

LABEL_CACHE_BYTES = 64 << 20  # ghost labels and owners' label arrays an actor keeps


class TileWorker:
    def __init__(self, store_url: str, tiles: list[int], *, cache_tiles: int = 2, backend: str = "cpu",
                 device: str | None = None, storage_options: dict | None = None):
        self.store_url = store_url
        self.tiles = frozenset(int(t) for t in tiles)
        self.backend, self.device = backend, device
        self.storage_options = storage_options
        self._store = None
        self._cache = LRU(int(cache_tiles), size=lambda tile: 1)  # counted in tiles
        self._labels = LRU(LABEL_CACHE_BYTES)
        self.n_loads = self.n_renders = 0
        self.load_s = self.render_s = 0.0  # seconds spent loading tiles / rendering them
        self.peak_private = 0  # bytes: the largest private RSS seen during a render call (memory.py)

    @property
    def store(self):
        if self._store is None:
            self._store = open_store(self.store_url, storage_options=self.storage_options)
        return self._store

    def _load(self, t: int):
        t0 = time.perf_counter()
        tile = self.store.load_tile(t)
        self.load_s += time.perf_counter() - t0
        self.n_loads += 1
        return tile

    def _tile(self, t: int):
        if t not in self.tiles:
            raise ValueError(f"tile {t} is not owned by this actor")
        return self._cache.get(t, lambda: self._load(t))

    def render(self, t: int, cams: list[Camera], spec: ChannelSpec | None = None, cull: bool = False):
        """Partials (TilePartial | None) of tile ``t`` for each camera of ``cams``: one load, every view.
        Returned as separate objects (the caller asks for ``num_returns=len(cams)``); with ``spec``, its
        channels blended in the same pass; ``cull``: the cameras are small windows (``window_tile``)."""
        with PeakSampler() as mem:
            tile = self._tile(int(t))
            crash_once_if_asked(int(t))
            out = []
            t0 = time.perf_counter()
            feats = None
            for cam in cams:
                draw = window_tile(tile, cam) if cull else tile
                if draw is None:
                    out.append(None)
                    continue
                if spec is not None and (feats is None or draw is not tile):
                    feats = tile_channel_rows(self.store, draw, spec, self._labels)
                out.append(render_tile(draw, cam, backend=self.backend, device=self.device, features=feats))
                self.n_renders += 1
            self.render_s += time.perf_counter() - t0
        self.peak_private = max(self.peak_private, mem.peak)
        return out[0] if len(out) == 1 else tuple(out)

    def info(self) -> dict:
        import ray

        return {"pid": os.getpid(), "node": ray.get_runtime_context().get_node_id(), "tiles": sorted(self.tiles),
                "loads": self.n_loads, "renders": self.n_renders, "load_s": self.load_s, "render_s": self.render_s,
                "peak_private_bytes": self.peak_private,
                "peak_rss_bytes": peak_rss_bytes()}


def composite_view(height: int, width: int, refs: list, n_channels: int = 0, image: bool = True):
    """(rgb [H, W, 3] float32, max_id [H, W] int64, max_weight [H, W] float32) or None when not ``image``,
    the ``n_channels`` coverage masks bit-packed (np.packbits of [S, H, W] bool) or None, and where each
    tile drew (DrawnBlocks, ``RenderedView.drawn``), of the partials ``refs`` (ObjectRefs of TilePartial |
    None, front to back), black background."""
    import ray

    acc = FrontToBack(height, width)
    drawn = BlockRecorder(height, width)
    for ref in refs:  # one partial in memory at a time
        tp: TilePartial | None = ray.get(ref)
        acc.add(tp)
        drawn.add(tp)
        del tp
    r = RenderResult.from_partial(acc.result())
    packed = None
    if n_channels:
        packed = np.packbits(coverage_masks(r.feature, r.alpha, n_channels))
    return ((r.rgb, r.max_id, r.max_weight) if image else None), packed, drawn.result()
