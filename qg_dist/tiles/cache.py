"""A bounded LRU of loaded tiles, so views rendered one after another do not re-read every tile.

    cache = TileCache(store, budget_bytes=512 << 20)
    render_store(store, cam, cache=cache)      # loads through the cache

The budget counts the arrays of each cached tile (own Gaussians, ghosts, labels, and what its first render
memoises on it); a tile larger than the
whole budget is loaded and not kept. Memory of a render through the cache: the budget + one tile + one
frame, whatever the scene's size. ``budget_bytes=0`` disables caching (each load reads the store).
"""

from __future__ import annotations

from collections import OrderedDict

from qg_dist.store.tile import Tile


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
    from qg_dist.tiles.drawn import memo_nbytes

    return n + memo_nbytes(tile)  # what rendering adds to a cached tile (qg_dist.tiles.drawn)


class TileCache:
    def __init__(self, store, budget_bytes: int = 512 << 20):
        self.store = store
        self.budget = int(budget_bytes)
        self._tiles: OrderedDict[int, tuple[Tile, int]] = OrderedDict()
        self.bytes = 0
        self.hits = self.misses = 0

    def peek(self, tile_id: int) -> Tile | None:
        """The tile if it is cached (no read, no LRU update), else None."""
        hit = self._tiles.get(int(tile_id))
        return None if hit is None else hit[0]

    def load(self, tile_id: int) -> Tile:
        t = int(tile_id)
        hit = self._tiles.get(t)
        if hit is not None:
            self._tiles.move_to_end(t)
            self.hits += 1
            return hit[0]
        self.misses += 1
        tile = self.store.load_tile(t)
        size = tile_nbytes(tile)
        if size <= self.budget:
            # evict first, so the budget holds while the new tile is added
            while self._tiles and self.bytes + size > self.budget:
                _, (_, s) = self._tiles.popitem(last=False)
                self.bytes -= s
            self._tiles[t] = (tile, size)
            self.bytes += size
        return tile

    def clear(self) -> None:
        self._tiles.clear()
        self.bytes = 0
