"""Where the query pipeline gets Gaussian centres from: an array in memory, or a tile store.

    src = ArrayPositions(scene.positions)   # monolithic: wraps the [N, 3] array (no copy)
    src = StorePositions(store)             # a TileStore: reads only the tiles it needs
    src.take(ids)                           # [m, 3] float32, rows in the order of ids (input vertex ids)
    src.in_box(lo, hi)                      # sorted ids whose centre lies in [lo, hi] (inclusive)
    src.in_box_positions(lo, hi)            # (ids, their centres) in one pass

The pipeline (qg_dist/query/pipeline.py, complete.py, outputs.py) only talks to this interface, so a query
on a store never holds all N positions: ``in_box`` reads only the tiles whose centre bounds meet the box,
``take`` only the tiles that own the ids. StorePositions keeps the centres and source ids of recently used
tiles in a bounded LRU (``cache_bytes``; 16 bytes per Gaussian), so repeated calls (fusion over views,
clustering, completion) do not re-read tiles, and remembers the centres of its last ``take`` (``memo_bytes``)
so that later takes of a subset of those ids skip the id index.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from qg_dist.util.lru import SubsetMemo


class ArrayPositions:
    """Centres held in memory: ``positions`` [N, 3], row = input vertex id."""

    def __init__(self, positions: np.ndarray):
        self.array = positions

    def __len__(self) -> int:
        return int(self.array.shape[0])

    def take(self, ids: np.ndarray) -> np.ndarray:
        return self.array[np.asarray(ids, np.int64)]

    def in_box(self, lo, hi) -> np.ndarray:
        return np.flatnonzero(np.all((self.array >= lo) & (self.array <= hi), axis=1))

    def in_box_positions(self, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        ids = self.in_box(lo, hi)
        return ids, self.array[ids]

    def sample(self, max_n: int) -> np.ndarray:
        """A strided sample of at most ~max_n centres (bounds, view generation)."""
        step = max(1, len(self) // max_n)
        return np.asarray(self.array[::step])


class StorePositions:
    """Centres of a :class:`~qg_dist.store.reader.TileStore`, read tile by tile."""

    def __init__(self, store, *, cache_bytes: int = 256 << 20, memo_bytes: int = 64 << 20):
        self.store = store
        self.cache_bytes = int(cache_bytes)
        self._memo = SubsetMemo(memo_bytes)  # the centres of the last computed take
        self._cache: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._bytes = 0
        self.tiles_read = 0

    def __len__(self) -> int:
        return self.store.n_gaussians

    def _tile(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """(positions [n, 3] float32, source ids [n] int64 increasing) of tile t."""
        from qg_dist.store import schema

        hit = self._cache.get(t)
        if hit is not None:
            self._cache.move_to_end(t)
            return hit
        root, where = self.store._root, self.store.tile_url(t)
        g = schema.tile_group(t)
        try:
            pos = np.asarray(root[f"{g}/positions"][...], np.float32)
            src = np.asarray(root[f"{g}/source_index"][...], np.int64)
        except Exception as exc:
            from qg_dist.errors import QGInputError

            raise QGInputError(where, f"tile {t} cannot be read ({type(exc).__name__}: {exc}); the store is "
                                      "damaged: re-run qg tile --overwrite") from None
        self.tiles_read += 1
        size = pos.nbytes + src.nbytes
        if size <= self.cache_bytes:
            self._cache[t] = (pos, src)
            self._bytes += size
            while self._bytes > self.cache_bytes:
                _, (p, s) = self._cache.popitem(last=False)
                self._bytes -= p.nbytes + s.nbytes
        return pos, src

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
        from qg_dist.store import schema

        step = max(1, self.store.n_gaussians // max_n)
        parts = [np.asarray(self.store._root[f"{schema.tile_group(t)}/positions"][::step], np.float32)
                 for t in range(self.store.n_tiles) if self.store.index.count[t] > 0]
        return np.concatenate(parts) if parts else np.zeros((0, 3), np.float32)


def as_positions(positions):
    """A positions source from an array (wrapped) or a source (returned as is)."""
    if hasattr(positions, "take") and hasattr(positions, "in_box"):
        return positions
    return ArrayPositions(positions)
