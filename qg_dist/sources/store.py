"""A kd tile store read tile by tile: the store's ``SceneSource``.

Views render through the tiles (sort-last, :mod:`qg_dist.sortlast`), centres are read per tile
(:class:`qg_dist.store.positions.StorePositions`), instance PLYs gather only the rows they need. One LRU
of ``cache_bytes`` holds everything the source keeps between calls (loaded tiles with their render memo,
tiles' centres, label arrays), so that budget bounds the process whatever the store's size; the driver
never holds the whole scene. Channels (label sets, id sets) are evaluated per tile on the rows it draws:
its own rows, then its ghosts (``tile_channel_rows``; tile actors call the same function).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.errors import QGInputError
from qg_dist.render.channels import ChannelSpec
from qg_dist.render.types import RenderResult
from qg_dist.scene.label_bounds import LabelBounds
from qg_dist.scene.model import GaussianScene
from qg_dist.sortlast.cache import TileCache, shared_lru
from qg_dist.sortlast.render import render_store
from qg_dist.sources.identity import digest
from qg_dist.store.gather import gather_labels, gather_scene, ids_with_labels
from qg_dist.store.label_bounds import store_label_bounds
from qg_dist.store.positions import StorePositions
from qg_dist.store.reader import TileStore, open_store
from qg_dist.store.tile import Tile
from qg_dist.util.lru import LRU

DEFAULT_CACHE_BYTES = 256 << 20


def tile_draw_ids(tile: Tile) -> np.ndarray:
    """[n_own + n_ghosts] int64: source ids of the rows a tile draws (own, then ghosts)."""
    if tile.ghost_index is None or len(tile.ghost_index) == 0:
        return tile.source_index
    return np.concatenate([tile.source_index, tile.ghost_index])


def tile_draw_labels(store: TileStore, tile: Tile, lru: LRU | None) -> np.ndarray | None:
    """[n_own + n_ghosts] int32: labels of the rows a tile draws (own, then ghosts); the ghosts' labels are
    stored with the ghosts (stores written since 2026-12-17), else looked up from their owners once per tile
    (kept in ``lru``: at 10^8 that lookup reads hundreds of index chunks per tile). None for a store without
    labels."""
    if tile.labels is None:
        return None
    if tile.ghost_index is None or len(tile.ghost_index) == 0:
        return tile.labels
    if tile.ghost_labels is not None:  # kept with the ghosts by the import
        return np.concatenate([tile.labels, tile.ghost_labels])

    def ghosts():
        return gather_labels(store, tile.ghost_index, lru)

    g = ghosts() if lru is None or tile.part else lru.get(("ghost_labels", tile.id), ghosts)
    return np.concatenate([tile.labels, g])


def tile_channel_rows(store: TileStore, tile: Tile, spec: ChannelSpec, lru: LRU | None = None) -> np.ndarray:
    """[n_own + n_ghosts, S] float32: the channels of the rows ``tile`` draws."""
    return spec.rows(tile_draw_ids(tile), tile_draw_labels(store, tile, lru))


class StoreSource:
    kind = "store"

    def __init__(self, store: TileStore, *, cache_bytes: int = DEFAULT_CACHE_BYTES):
        self.store = store
        self.location = store.url
        self.lru = shared_lru(int(cache_bytes))
        self.tiles = TileCache(store, lru=self.lru)
        self._positions = StorePositions(store, lru=self.lru)
        self.tiles_rendered = self.tile_renders = 0
        self.labels_path: str | None = None  # the labels are in the store (its identity covers them)
        self._bounds: LabelBounds | None = None

    @classmethod
    def open(cls, url: str, *, cache_bytes: int = DEFAULT_CACHE_BYTES, storage_options: dict | None = None):
        return cls(open_store(url, storage_options=storage_options), cache_bytes=cache_bytes)

    def __len__(self) -> int:
        return self.store.n_gaussians

    @property
    def positions(self) -> StorePositions:
        return self._positions

    def identity(self) -> str:
        idx = self.store.index
        arrays = b"".join(np.ascontiguousarray(a).tobytes() for a in (idx.count, idx.ghost_count))
        url = str(self.store.url)
        if "://" not in url:  # a local store is the same store whichever way its path is spelled
            url = str(Path(url).resolve())
        return digest("store", url, self.store.attrs, arrays)

    def render(self, cam: Camera, *, backend: str = "cpu", device: str | None = None,
               channels: ChannelSpec | None = None, background=(0.0, 0.0, 0.0),
               stats: dict | None = None, tiles: np.ndarray | None = None, cull: bool = False) -> RenderResult:
        """``SceneSource.render``; ``stats`` gets ``drawn`` (where each tile drew, DrawnBlocks) among the
        render's counts."""
        if channels is not None and channels.needs_labels and not self.store.has_labels:
            raise QGInputError(self.location, "the store has no labels (import it with qg tile --labels L.npy)")
        feats = None if channels is None else (lambda tile: tile_channel_rows(self.store, tile, channels, self.lru))
        st: dict = {}
        part = render_store(self.store, cam, backend=backend, features=feats, stats=st, device=device,
                            cache=self.tiles, only=tiles, cull=cull)
        self.tile_renders += st["rendered"]
        self.tiles_rendered += st["tiles"]
        if stats is not None:
            stats.update(st, tile_reads=self.tiles.misses)
        r = RenderResult.from_partial(part, background)
        if channels is not None and r.feature is None:  # no tile reached the image
            r.feature = np.zeros(r.alpha.shape + (channels.n,), np.float32)
        return r

    def subset(self, ids: np.ndarray) -> GaussianScene:
        return gather_scene(self.store, ids, cached=self.tiles.peek)

    def labelled(self, labels_path: str | None) -> "StoreSource":
        if labels_path is not None:
            raise QGInputError(labels_path, "a store carries its labels (qg tile --labels): drop --labels")
        if not self.store.has_labels:
            raise QGInputError(self.location, "needs instance labels, and the store has none (import it with "
                                              "qg tile --labels L.npy)")
        return self

    @property
    def labels(self) -> None:
        return None

    def label_bounds(self) -> LabelBounds | None:
        """Each instance's centre box and largest scale (None for a store without labels): from the index
        (``qg tile --labels`` writes them), else one pass over the tiles' labels, centres and scales; made
        once per source."""
        if not self.store.has_labels:
            return None
        if self._bounds is None:  # written by the import, else one pass over the tiles
            self._bounds = self.store.instance_bounds() or store_label_bounds(self.store, progress=True)
        return self._bounds

    def ground_truth(self, label_sets: Sequence[Sequence[int]]) -> list[np.ndarray]:
        return ids_with_labels(self.store, list(label_sets), self.lru)

    def visibility(self, cams: Sequence[Camera], *, backend: str = "cpu", progress: bool = False) -> None:
        return None

    def tile_store_url(self) -> str:
        return self.store.url

    def report(self) -> dict:
        return {"kind": self.kind, "n_gaussians": len(self), "tiles": self.store.n_tiles,
                "tile_reads": self.tiles.misses, "tile_cache_hits": self.tiles.hits,
                "tile_renders": self.tile_renders, "positions_tiles_read": self._positions.tiles_read}
