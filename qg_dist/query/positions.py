"""Where the query pipeline gets Gaussian centres from: the ``Positions`` interface.

    src.take(ids)                           # [m, 3] float32, rows in the order of ids (input vertex ids)
    src.in_box(lo, hi)                      # sorted ids whose centre lies in [lo, hi] (inclusive)
    src.in_box_positions(lo, hi)            # (ids, their centres) in one pass
    src.sample(max_n)                       # a strided sample of about max_n centres (bounds, views)

The pipeline (qg_dist/query/pipeline.py, complete.py) only talks to this interface, so a query on a store
never holds all N positions. ``ArrayPositions`` wraps an [N, 3] array in memory; a tile store's source is
:class:`qg_dist.store.positions.StorePositions` (reads only the tiles it needs). A scene source gives the
right one (``source.positions``, qg_dist/sources).
"""

from __future__ import annotations

import threading
from typing import Protocol

import numba as nb
import numpy as np

from qg_dist.query.box_index import BoxIndex

INDEX_MIN = 1 << 18  # scenes with at least this many centres answer box queries from a grid (box_index.py)


class Positions(Protocol):
    def __len__(self) -> int: ...

    def take(self, ids: np.ndarray) -> np.ndarray: ...

    def in_box(self, lo, hi) -> np.ndarray: ...

    def in_box_positions(self, lo, hi) -> tuple[np.ndarray, np.ndarray]: ...

    def sample(self, max_n: int) -> np.ndarray: ...


class ArrayPositions:
    """Centres held in memory: ``positions`` [N, 3], row = input vertex id. From ``INDEX_MIN`` centres on,
    the first ``in_box`` buckets them on a grid (qg_dist/query/box_index.py, kept): a box then costs what it
    holds, not N. The centres must not change after that (a scene's never do)."""

    def __init__(self, positions: np.ndarray):
        self.array = positions
        self._index: BoxIndex | None = None
        self._index_lock = threading.Lock()

    def box_index(self) -> BoxIndex | None:
        """The grid over the centres (made on first use; None below INDEX_MIN or for other layouts)."""
        a = self.array
        if len(self) < INDEX_MIN or a.ndim != 2 or a.shape[1] != 3 or a.dtype not in (np.float32, np.float64) \
                or not a.flags.c_contiguous:
            return None
        if self._index is None:
            with self._index_lock:  # completion asks from several threads at once: one build
                if self._index is None:
                    self._index = BoxIndex(a)
        return self._index

    def __len__(self) -> int:
        return int(self.array.shape[0])

    def take(self, ids: np.ndarray) -> np.ndarray:
        ids = np.asarray(ids, np.int64)
        a = self.array
        if ids.ndim == 1 and len(ids) >= 4096 and a.ndim == 2 and a.shape[1] == 3 and a.flags.c_contiguous \
                and a.dtype in (np.float32, np.float64):
            out = _gather(a, ids)
            if out is not None:
                return out
        return a[ids]  # numpy's indexing (and its IndexError for an id out of range)

    def in_box(self, lo, hi) -> np.ndarray:
        lo = np.ascontiguousarray(np.broadcast_to(np.asarray(lo, np.float64), 3))
        hi = np.ascontiguousarray(np.broadcast_to(np.asarray(hi, np.float64), 3))
        a = self.array
        if a.ndim != 2 or a.shape[1] != 3 or a.dtype not in (np.float32, np.float64):
            return in_box_reference(a, lo, hi)
        index = self.box_index()
        ids = index.in_box(lo, hi) if index is not None else None
        return ids if ids is not None else np.flatnonzero(_box_mask(self.array, lo, hi))

    def in_box_positions(self, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        ids = self.in_box(lo, hi)
        return ids, self.array[ids]

    def sample(self, max_n: int) -> np.ndarray:
        """A strided sample of at most ~max_n centres (bounds, view generation)."""
        step = max(1, len(self) // max_n)
        return np.asarray(self.array[::step])


@nb.njit(parallel=True, cache=True, nogil=True)
def _gather_rows(a, ids, out):  # out[k] = a[ids[k]], ids within [0, len(a)) (checked by the caller)
    for k in nb.prange(ids.shape[0]):
        i = ids[k]
        out[k, 0], out[k, 1], out[k, 2] = a[i, 0], a[i, 1], a[i, 2]


def _gather(a: np.ndarray, ids: np.ndarray) -> np.ndarray | None:
    """``a[ids]`` for rows of 3 (the fast path of ``take``: numpy's fancy indexing of [N, 3] rows is ~10x
    slower), None when an id is out of range (numpy then raises, or wraps a negative id, as it does)."""
    if ids.min() < 0 or ids.max() >= a.shape[0]:
        return None
    out = np.empty((len(ids), 3), a.dtype)
    _gather_rows(a, ids, out)
    return out


@nb.njit(parallel=True, cache=True, nogil=True)
def _box_mask(pts, lo, hi):  # pts [N, 3] float -> bool [N]: lo <= p <= hi on every axis (NaN: outside)
    out = np.empty(pts.shape[0], np.bool_)
    for i in nb.prange(pts.shape[0]):
        x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
        out[i] = lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]
    return out


def in_box_reference(positions: np.ndarray, lo, hi) -> np.ndarray:
    """Sorted ids of the centres in [lo, hi] (inclusive), in numpy: the reference of ``_box_mask``."""
    return np.flatnonzero(np.all((positions >= lo) & (positions <= hi), axis=1))


def as_positions(positions) -> Positions:
    """A positions source from an [N, 3] array (wrapped) or a source (returned as is)."""
    if hasattr(positions, "take") and hasattr(positions, "in_box"):
        return positions
    return ArrayPositions(positions)
