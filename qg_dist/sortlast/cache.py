"""Loaded tiles kept between views, on the package's one bounded cache (:class:`qg_dist.util.lru.LRU`).

    cache = TileCache(store, budget_bytes=512 << 20)
    render_store(store, cam, cache=cache)      # loads through the cache

The budget counts the arrays of each cached tile (own Gaussians, ghosts, labels, and what its first render
memoises on it, ``qg_dist.sortlast.drawn.memo_nbytes``); a tile larger than the whole budget is loaded and
not kept. Memory of a render through the cache: the budget + one tile + one frame, whatever the scene's
size. ``budget_bytes=0`` disables caching (each load reads the store). A store source shares one LRU
between its tiles, centres and labels (``lru=``), so one budget bounds everything it keeps.
"""

from __future__ import annotations

from qg_dist.sortlast.drawn import memo_nbytes
from qg_dist.store.tile import Tile
from qg_dist.util.lru import LRU, nbytes_of


def tile_nbytes(tile: Tile) -> int:
    n = 0
    for sc in (tile.scene, tile.ghosts):
        if sc is None:
            continue
        n += sum(a.nbytes for a in (sc.positions, sc.scales, sc.quats, sc.opacity, sc.sh))
        n += 0 if sc.normals is None else sc.normals.nbytes
        n += sum(a.nbytes for a in sc.extra.values())
    for a in (tile.source_index, tile.labels, tile.ghost_index, tile.shared):
        n += 0 if a is None else a.nbytes
    return n + memo_nbytes(tile)


def _entry_nbytes(value) -> int:
    return tile_nbytes(value) if isinstance(value, Tile) else nbytes_of(value)


def shared_lru(budget_bytes: int) -> LRU:
    """An LRU sized for tiles and for arrays alike (what a store source shares between its caches)."""
    return LRU(budget_bytes, size=_entry_nbytes)


class TileCache:
    """Tiles of one store by id, in ``lru`` (a new one of ``budget_bytes`` unless given)."""

    def __init__(self, store, budget_bytes: int = 512 << 20, *, lru: LRU | None = None):
        self.store = store
        self.lru = shared_lru(budget_bytes) if lru is None else lru

    @property
    def budget(self) -> int:
        return self.lru.budget

    @property
    def bytes(self) -> int:
        return self.lru.bytes

    @property
    def hits(self) -> int:
        return self.lru.hits

    @property
    def misses(self) -> int:
        return self.lru.misses

    def peek(self, tile_id: int) -> Tile | None:
        """The tile if it is cached (no read, no LRU update), else None."""
        return self.lru.peek(("tile", int(tile_id)))

    def load(self, tile_id: int) -> Tile:
        t = int(tile_id)
        return self.lru.get(("tile", t), lambda: self.store.load_tile(t))

    def clear(self) -> None:
        self.lru.clear()
