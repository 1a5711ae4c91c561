"""Centres of a tile store, read tile by tile (the store's implementation of ``query.positions.Positions``).

    src = StorePositions(store)             # reads only the tiles it needs
    src.take(ids); src.in_box(lo, hi); src.in_box_positions(lo, hi); src.sample(max_n)

``in_box`` reads only the tiles whose centre bounds meet the box, ``take`` only the tiles that own the ids.
The centres and source ids of recently used tiles stay in a bounded LRU (16 bytes per Gaussian; a store
source shares one LRU between its loaded tiles, their centres and labels, and a tile already loaded for
rendering is used as is), so repeated calls (fusion over views, clustering, completion) do not re-read
tiles; the centres of the last ``take`` are remembered (``memo_bytes``) so that later takes of a subset of
those ids skip the id index.
"""

from __future__ import annotations

import numpy as np

from qg_dist.util.lru import LRU, SubsetMemo


class StorePositions:
    """Centres of a :class:`~qg_dist.store.reader.TileStore`. ``lru``: the cache to keep tiles' centres in
    (shared with a TileCache: a tile it holds is used as is), else a new one of ``cache_bytes``."""

    def __init__(self, store, *, cache_bytes: int = 256 << 20, memo_bytes: int = 64 << 20, lru: LRU | None = None):
        self.store = store
        self.lru = LRU(cache_bytes) if lru is None else lru
        self._memo = SubsetMemo(memo_bytes)  # the centres of the last computed take
        self.tiles_read = 0

    def __len__(self) -> int:
        return self.store.n_gaussians

    def _read(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        self.tiles_read += 1
        pos = self.store.tile_column(t, "positions").astype(np.float32, copy=False)
        src = self.store.tile_column(t, "source_index").astype(np.int64, copy=False)
        return pos, src

    def _tile(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """(positions [n, 3] float32, source ids [n] int64 increasing) of tile t."""
        loaded = self.lru.peek(("tile", t))
        if loaded is not None:
            return loaded.scene.positions, loaded.source_index
        return self.lru.get(("positions", t), lambda: self._read(t))

    def take(self, ids: np.ndarray) -> np.ndarray:
        ids = np.asarray(ids, np.int64).reshape(-1)
        hit = self._memo.get(ids)  # a subset of the last take's ids: no index lookup, no tile read
        if hit is not None:
            return hit[0]
        tiles, rows = self.store.locate(ids)
        out = np.empty((len(ids), 3), np.float32)
        for t in np.unique(tiles):
            sel = tiles == t
            out[sel] = self._tile(int(t))[0][rows[sel]]
        if len(ids) * 20 <= self._memo.budget:  # skip the unique sort when it cannot be kept
            uniq, first = np.unique(ids, return_index=True)
            self._memo.put(uniq, out[first])
        return out

    def tiles_meeting(self, lo, hi) -> np.ndarray:
        """Tiles whose centre bounds meet the box [lo, hi] (the others cannot hold a centre inside it)."""
        ix = self.store.index
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        meet = np.all((ix.centre_lo <= hi) & (ix.centre_hi >= lo), axis=1) & (ix.count > 0)
        return np.flatnonzero(meet)

    def in_box_positions(self, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        ids, pos = [], []
        for t in self.tiles_meeting(lo, hi):
            p, s = self._tile(int(t))
            m = np.all((p >= lo) & (p <= hi), axis=1)
            ids.append(s[m])
            pos.append(p[m])
        if not ids:
            return np.zeros(0, np.int64), np.zeros((0, 3), np.float32)
        ids, pos = np.concatenate(ids), np.concatenate(pos)
        order = np.argsort(ids, kind="stable")
        return ids[order], pos[order]

    def in_box(self, lo, hi) -> np.ndarray:
        return self.in_box_positions(lo, hi)[0]

    def sample(self, max_n: int) -> np.ndarray:
        """A strided sample of about max_n centres, read one tile at a time (not cached)."""
        step = max(1, self.store.n_gaussians // max_n)
        parts = [self.store.tile_column(t, "positions", slice(None, None, step)).astype(np.float32, copy=False)
                 for t in range(self.store.n_tiles) if self.store.index.count[t] > 0]
        return np.concatenate(parts) if parts else np.zeros((0, 3), np.float32)
