"""Rows of a tile store by input vertex id, read from the tiles that own them (never the whole scene).

    sub = gather_scene(store, ids)      # GaussianScene of the rows ``ids``, in the order of ids
    lab = gather_labels(store, ids)     # int32 labels of the rows ``ids`` (store imported with --labels)

Memory: one tile at a time plus the output rows; whole per-tile label arrays are kept in ``lru`` when given
(4 bytes per Gaussian: ghost lookups of neighbouring tiles hit the same few owners again and again).
"""

from __future__ import annotations

import numpy as np

from qg_dist.errors import QGInputError
from qg_dist.scene.model import GaussianScene
from qg_dist.util.lru import LRU


def gather_scene(store, ids: np.ndarray, *, cached=None) -> GaussianScene:
    """The Gaussians ``ids`` (input vertex ids, any order) as a scene, rows in the order of ``ids``;
    ``cached(tile_id) -> Tile | None`` (e.g. a TileCache's peek): a tile held in memory, used as is; from
    any other tile only the chunks holding the rows are read."""
    ids = np.asarray(ids, np.int64).reshape(-1)
    tiles, rows = store.locate(ids)
    parts, where = [], []
    for t in np.unique(tiles):
        sel = np.flatnonzero(tiles == t)
        tile = None if cached is None else cached(int(t))
        if tile is not None:
            parts.append(tile.scene.subset(rows[sel]))
        else:  # read the rows only: sorted unique for the store, then back to this selection's order
            u, inv = np.unique(rows[sel], return_inverse=True)
            parts.append(store.read_rows(int(t), u).subset(inv.ravel()))
        where.append(sel)
    if not parts:  # no rows: an empty scene with the store's columns
        return store.read_rows(int(np.argmax(store.index.count)), np.zeros(0, np.int64))
    sub = GaussianScene.concatenate(parts) if len(parts) > 1 else parts[0]
    if len(parts) > 1 and parts[0].extra:  # concatenate drops the extra per-vertex properties
        sub.extra = {k: np.concatenate([p.extra[k] for p in parts]) for k in parts[0].extra}
    back = np.empty(len(ids), np.int64)
    back[np.concatenate(where)] = np.arange(len(ids))
    return sub.subset(back)


def tile_labels(store, t: int, lru: LRU | None = None) -> np.ndarray:
    """The whole int32 label array of tile t (through ``lru`` when given)."""
    def read():
        return store.tile_column(int(t), "labels").astype(np.int32, copy=False)

    return read() if lru is None else lru.get(("labels", int(t)), read)


def gather_labels(store, ids: np.ndarray, lru: LRU | None = None) -> np.ndarray:
    """int32 [n] labels of the Gaussians ``ids`` (QGInputError when the store has none)."""
    if not store.has_labels:
        raise QGInputError(store.url, "the store has no labels (import it with qg tile --labels L.npy)")
    ids = np.asarray(ids, np.int64).reshape(-1)
    tiles, rows = store.locate(ids)
    out = np.empty(len(ids), np.int32)
    for t in np.unique(tiles):
        sel = tiles == t
        out[sel] = tile_labels(store, int(t), lru)[rows[sel]]
    return out


def ids_with_labels(store, label_sets: list, lru: LRU | None = None) -> list[np.ndarray]:
    """Per set of instance labels, the sorted source ids of the Gaussians carrying one of them: one pass
    over the tiles' label and source-index arrays (never the Gaussians themselves)."""
    if not store.has_labels:
        raise QGInputError(store.url, "the store has no labels (import it with qg tile --labels L.npy)")
    found: list[list[np.ndarray]] = [[] for _ in label_sets]
    wanted = [np.asarray(list(s), np.int32) for s in label_sets]
    for t in range(store.n_tiles):
        lab = tile_labels(store, t, lru)
        src = None
        for k, w in enumerate(wanted):
            hit = np.isin(lab, w)
            if hit.any():
                if src is None:
                    src = store.tile_column(t, "source_index").astype(np.int64, copy=False)
                found[k].append(src[hit])
    return [np.sort(np.concatenate(f)) if f else np.empty(0, np.int64) for f in found]
