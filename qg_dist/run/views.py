"""The query views of a run: kept in memory (bounded), persisted in the run cache, rendered when missing.

    views = ViewStore(cams, run_cache)
    v = views.cached(i)          # RenderedView from memory or the run cache, else None
    views.add(v)                 # a view just rendered: persisted and kept
    v = views.get(i, executor)   # any view (e.g. for a preview): cached, else rendered now

Memory: at most ``keep_bytes`` of views (24 bytes per pixel) stay in memory between batches, the most
recently used; the rest come back from the run cache (or are rendered again when there is none).
"""

from __future__ import annotations

from qg_dist.cameras.model import Camera
from qg_dist.query.views import RenderedView
from qg_dist.run.cache import RunCache
from qg_dist.util.lru import LRU

KEEP_BYTES = 512 << 20


def view_nbytes(v: RenderedView) -> int:
    return v.rgb.nbytes + v.max_id.nbytes + v.max_weight.nbytes


class ViewStore:
    def __init__(self, cams: list[Camera], run_cache: RunCache | None, *, keep_bytes: int = KEEP_BYTES):
        self.cams = cams
        self.run_cache = run_cache
        self._mem = LRU(keep_bytes, size=view_nbytes)

    def cached(self, i: int) -> RenderedView | None:
        v = self._mem.peek(i)
        if v is None and self.run_cache is not None:
            v = self.run_cache.view(i, self.cams[i])
            if v is not None:
                self._mem.put(i, v)
        return v

    def add(self, v: RenderedView) -> None:
        if self.run_cache is not None:
            self.run_cache.put_view(v)
        self._mem.put(v.index, v)

    def get(self, i: int, executor) -> RenderedView:
        v = self.cached(i)
        if v is None:
            v = executor.render_views(self.cams, [i])[0]
            self.add(v)
        return v
