"""Open a tile store, read its index and load tiles, with a clear error for anything wrong.

    store = open_store("city.zarr")            # or "s3://bucket/city.zarr", storage_options={...}
    order = front_to_back(store.tree, cam.center)
    tile = store.load_tile(order[0])           # Tile: scene, source_index, labels

Every problem is a ``QGInputError`` naming the store or the tile: not a store, an interrupted import
(``STORE.zarr.partial`` beside it, or ``complete`` false), another schema version, a missing tile group,
a tile array with missing chunks, a chunk that fails its checksum or does not decode, counts that disagree
with the index. ``load_tile`` checks that every chunk of the tile exists (one listing per array), because
zarr reads a missing chunk as its fill value; ``verify=False`` skips that.

Notes: opening reads the root metadata and the index (O(T) values, plus nothing per Gaussian); a tile
load reads only that tile's chunks: memory is the tile (~250 bytes per Gaussian at SH degree 3).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from qg_dist.errors import QGInputError
from qg_dist.scene.label_bounds import LabelBounds
from qg_dist.scene.model import GaussianScene
from qg_dist.store import schema
from qg_dist.store.kdtree import KdTree
from qg_dist.store.location import Location, parse_location
from qg_dist.store.tile import Tile, TileIndex, clip_box, clip_boxes
from qg_dist.store.writer import read_root_attrs
from qg_dist.util.lru import LRU, SubsetMemo

LOCATE_MEMO_BYTES = 64 << 20  # the last located id set (ids int64, owner and row int32)
# whole chunks of index/owner and index/row kept (LRU): 8 bytes per Gaussian hold the whole index of a
# 1.6e7-Gaussian store. Below the index size a query's sweeps over ids spread across the city thrash it
# (a 1e7 store needs 78 MB: at 64 MB every lookup re-read every chunk, 9 s of a warm category query).
INDEX_CACHE_BYTES = 128 << 20


def is_tile_store(url: str | os.PathLike, storage_options: dict | None = None) -> bool:
    """Whether ``url`` holds a tile store (complete or not); for commands that take a SCENE or a STORE."""
    try:
        loc = parse_location(url, storage_options)
        return read_root_attrs(loc) is not None or loc.with_suffix(schema.PARTIAL_SUFFIX).exists()
    except Exception:
        return False


@dataclass
class TileStore:
    url: str
    attrs: dict  # the root description (schema.ROOT_ATTR)
    tree: KdTree
    index: TileIndex
    _root: object
    _loc: Location
    _locate_memo: SubsetMemo = field(default_factory=lambda: SubsetMemo(LOCATE_MEMO_BYTES), repr=False)
    _index_lru: LRU = field(default_factory=lambda: LRU(INDEX_CACHE_BYTES), repr=False)

    @cached_property
    def clip_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo [T, 3], hi [T, 3]): every tile's clip box (qg_dist.store.tile.clip_box), computed once."""
        return clip_boxes(self.tree)

    @property
    def n_gaussians(self) -> int:
        return int(self.attrs["n_gaussians"])

    @property
    def n_tiles(self) -> int:
        return int(self.attrs["n_tiles"])

    @property
    def sh_degree(self) -> int:
        return int(self.attrs["sh_degree"])

    @property
    def has_labels(self) -> bool:
        return bool(self.attrs.get("has_labels"))

    def instance_bounds(self):
        """Each instance's centre box and largest scale (LabelBounds) as the import wrote them in the index,
        or None (no labels, or a store written before they were)."""
        if not self.has_labels or "instance_label" not in self._root["index"]:
            return None
        ig = self._root["index"]
        return LabelBounds.from_arrays({f: ig[name][...] for name, f in schema.INSTANCE_ARRAYS.items()})

    def tile_url(self, tile_id: int) -> str:
        return f"{self.url}/{schema.tile_group(tile_id)}"

    def load_tile(self, tile_id: int, *, verify: bool = True, ghosts: bool = True) -> Tile:
        """The Gaussians of tile ``tile_id`` (rows in increasing source index); ``ghosts``: also its ghost
        copies, ``shared`` flags and clip box (what exact sort-last rendering needs)."""
        t = int(tile_id)
        if not 0 <= t < self.n_tiles:
            raise QGInputError(self.url, f"tile {t} does not exist (the store has {self.n_tiles} tiles)")
        where = self.tile_url(t)
        if verify and not self._loc.has(f"{schema.tile_group(t)}/zarr.json"):
            raise QGInputError(where, f"tile {t} is missing from the store (the store is damaged: "
                                      "re-run qg tile --overwrite)")
        try:
            g = self._root[schema.tile_group(t)]
        except KeyError:
            raise QGInputError(where, f"tile {t} is missing from the store") from None
        if g.attrs.get("complete") is not True:
            raise QGInputError(where, f"tile {t} is incomplete (re-run qg tile to finish the import)")
        n, n_ghosts = int(self.index.count[t]), int(self.index.ghost_count[t])
        names = list(schema.TILE_COLUMNS) + [c for c in ("labels", "normals") if self._has_column(c)]
        names += [f"extra/{e}" for e in self.attrs.get("extra", [])]
        rows = {name: n for name in names}
        if ghosts:
            rows["shared"] = n
            rows.update({f"ghosts/{name}": n_ghosts for name in schema.GHOST_COLUMNS})
            if self.attrs.get("ghost_labels"):
                rows["ghosts/labels"] = n_ghosts
        cols = self._read_all(g, rows, t, where, verify)
        src = cols["source_index"]
        if verify and n and (src.min() < 0 or np.any(np.diff(src) <= 0) or src.max() >= self.n_gaussians):
            raise QGInputError(where, f"tile {t}: source_index is damaged (not increasing ids in [0, N))")
        scene = self._scene_of(cols.__getitem__)
        tile = Tile(t, scene, src.astype(np.int64, copy=False), cols.get("labels"))
        if ghosts:
            shared = cols["shared"]
            gc = {name: cols[f"ghosts/{name}"] for name in schema.GHOST_COLUMNS}
            if verify and np.any(shared > 1):
                raise QGInputError(where, f"tile {t}: array shared is damaged")
            tile.shared = shared.astype(bool)
            tile.ghosts = GaussianScene(gc["positions"], gc["scales"], gc["quats"], gc["opacity"], gc["sh"])
            tile.ghost_index = gc["source_index"].astype(np.int64, copy=False)
            tile.ghost_labels = cols.get("ghosts/labels")
            tile.clip_lo, tile.clip_hi = clip_box(self.tree, t)
        return tile

    def read_rows(self, tile_id: int, rows: np.ndarray) -> GaussianScene:
        """Rows ``rows`` (sorted, unique) of tile ``tile_id`` as a scene, reading only the chunks that hold
        them: an instance's PLY needs a few thousand rows of a 250,000-row tile."""
        t = int(tile_id)
        where = self.tile_url(t)
        g = self._root[schema.tile_group(t)]
        rows = np.asarray(rows, np.int64)

        def col(name):
            try:
                arr = g[name]
                return np.asarray(arr.get_orthogonal_selection((rows,) + (slice(None),) * (arr.ndim - 1)))
            except Exception as exc:
                raise QGInputError(where, f"tile {t}: array {name} cannot be read ({type(exc).__name__}: "
                                          f"{exc}); the store is damaged: re-run qg tile --overwrite") from None

        return self._scene_of(col)

    def _scene_of(self, col) -> GaussianScene:
        """A tile's scene from ``col(name) -> array`` for each stored column."""
        return GaussianScene(
            positions=col("positions"), scales=col("scales"), quats=col("quats"), opacity=col("opacity"),
            sh=col("sh"), normals=col("normals") if self._has_column("normals") else None,
            extra={e: col(f"extra/{e}") for e in self.attrs.get("extra", [])},
        )

    def _open(self, g, name: str, t: int, where: str, n: int, verify: bool):
        try:
            arr = g[name]
        except KeyError:
            raise QGInputError(where, f"tile {t}: array {name} is missing") from None
        if arr.shape[:1] != (n,):
            raise QGInputError(where, f"tile {t}: array {name} has {arr.shape[0]} rows, the index says {n}")
        if verify and arr.nchunks_initialized != arr.nchunks:
            raise QGInputError(where, f"tile {t}: array {name} has {arr.nchunks_initialized} of its {arr.nchunks} "
                                      "chunks (the store is damaged: re-run qg tile --overwrite)")
        return arr

    def _read_all(self, g, rows: dict[str, int], t: int, where: str, verify: bool) -> dict[str, np.ndarray]:
        """The arrays ``rows`` (name -> expected rows) of a tile group, read concurrently."""
        arrs = {name: self._open(g, name, t, where, n, verify) for name, n in rows.items()}
        got = _read_concurrently(arrs)
        for name, v in got.items():
            if isinstance(v, BaseException):  # checksum mismatch, truncated or undecodable chunk
                raise _damaged(where, t, name, v)
        return got

    def _has_column(self, name: str) -> bool:
        return bool(self.attrs.get("has_labels" if name == "labels" else "has_normals"))

    def locate(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tile [n] int32, row [n] int32) of the input vertices ``ids`` [n] (any order, repeats allowed)."""
        ids = np.asarray(ids, np.int64).reshape(-1)
        if ids.size == 0:
            return np.zeros(0, np.int32), np.zeros(0, np.int32)
        if ids.min() < 0 or ids.max() >= self.n_gaussians:
            raise QGInputError(self.url, f"Gaussian id out of range [0, {self.n_gaussians})")
        uniq, inv = np.unique(ids, return_inverse=True)
        memo = self._locate_memo
        hit = memo.get(uniq)  # a subset of the last ids located (a query's later stages): no index reads
        if hit is not None:
            return hit[0][inv], hit[1][inv]
        owner, row = self._index_column("owner", uniq), self._index_column("row", uniq)
        if np.any(owner < 0) or np.any(row < 0):
            raise QGInputError(f"{self.url}/index", "owner/row index is damaged")
        owner, row = owner.astype(np.int32), row.astype(np.int32)
        memo.put(uniq, owner, row)
        return owner[inv], row[inv]

    def _index_column(self, name: str, uniq: np.ndarray) -> np.ndarray:
        """index/<name>[uniq] for sorted unique ids, read as whole chunks through a bounded LRU: a query
        looks up the same neighbourhood of ids many times (fusion, clustering, completion, outputs), and
        one contiguous chunk read costs far less than a scattered selection."""
        arr = self._root["index"][name]
        cs, n = int(arr.chunks[0]), int(arr.shape[0])
        lru = self._index_lru
        out = np.empty(len(uniq), np.int64)
        chunk_of = uniq // cs
        for part in np.split(np.arange(len(uniq)), np.flatnonzero(np.diff(chunk_of)) + 1):
            c = int(chunk_of[part[0]])
            block = lru.get((name, c), lambda: np.asarray(arr[c * cs:min((c + 1) * cs, n)]))
            out[part] = block[uniq[part] - c * cs]
        return out

    def tile_column(self, tile_id: int, name: str, rows=slice(None)) -> np.ndarray:
        """One stored array of a tile (``positions``, ``source_index``, ``labels``, ...), whole or the rows
        ``rows`` (a slice, e.g. ``slice(None, None, step)`` for a strided sample), without loading the tile;
        a damaged or missing array is a QGInputError naming the tile."""
        t = int(tile_id)
        try:
            return np.asarray(self._root[f"{schema.tile_group(t)}/{name}"][rows])
        except Exception as exc:
            raise QGInputError(self.tile_url(t), f"tile {t}: array {name} cannot be read ({type(exc).__name__}: "
                                                 f"{exc}); the store is damaged: re-run qg tile --overwrite") from None

    def positions_of(self, ids: np.ndarray) -> np.ndarray:
        """Centres [n, 3] float32 of the input vertices ``ids``, reading only the tiles that hold them."""
        tiles, rows = self.locate(ids)
        out = np.empty((len(tiles), 3), np.float32)
        for t in np.unique(tiles):
            sel = tiles == t
            arr = self._root[f"{schema.tile_group(int(t))}/positions"]
            out[sel] = np.asarray(arr.get_orthogonal_selection((rows[sel], slice(None))))
        return out


def _damaged(where: str, t: int, name: str, exc: BaseException) -> QGInputError:
    return QGInputError(where, f"tile {t}: array {name} cannot be read ({type(exc).__name__}: {exc}); the store "
                               "is damaged: re-run qg tile --overwrite")


def _read_concurrently(arrs: dict) -> dict:
    """key -> the whole array ``arrs[key]`` (a zarr array), or the exception reading it raised: all read at
    once, so that zarr decodes their chunks in its thread pool (~1.5x faster on 2 cores than one array after
    another). A zarr without async arrays reads them one after another."""
    import asyncio

    from zarr.core.sync import sync

    def one(a):
        try:
            return np.asarray(a[...])
        except Exception as exc:
            return exc

    if not all(hasattr(a, "_async_array") for a in arrs.values()):
        return {k: one(a) for k, a in arrs.items()}

    async def read():
        return await asyncio.gather(*[a._async_array.getitem(...) for a in arrs.values()], return_exceptions=True)

    return {k: (v if isinstance(v, BaseException) else np.asarray(v)) for k, v in zip(arrs, sync(read()))}


def open_store(url: str | os.PathLike, *, storage_options: dict | None = None) -> TileStore:
    """Open a complete tile store (path or fsspec URL); QGInputError naming the problem otherwise."""
    import zarr

    loc = parse_location(url, storage_options)
    where = loc.url
    partial = loc.with_suffix(schema.PARTIAL_SUFFIX)
    if not loc.exists():
        if partial.exists():
            raise QGInputError(where, "incomplete tile store: an import into it was interrupted "
                                      f"({partial.url} is left); re-run qg tile to finish it")
        raise QGInputError(where, "no tile store here (no zarr.json)")
    attrs = read_root_attrs(loc)
    if attrs is None:
        raise QGInputError(where, "not a qg tile store (a zarr hierarchy without the qg_tile_store attribute)")
    if attrs.get("format") != schema.FORMAT or attrs.get("version") != schema.VERSION:
        raise QGInputError(where, f"tile store format {attrs.get('format')} v{attrs.get('version')}, this "
                                  f"qg-dist reads {schema.FORMAT} v{schema.VERSION}: re-run qg tile")
    if attrs.get("complete") is not True:
        raise QGInputError(where, "incomplete tile store: its import did not finish; re-run qg tile to resume it")
    try:
        root = zarr.open_group(loc.zarr_store(read_only=True), mode="r", zarr_format=3)
        ig = root["index"]
        tree = KdTree.from_arrays({k: ig[k][...] for k in schema.KD_ARRAYS})
        index = TileIndex.from_arrays({k: ig[k][...] for k in schema.TILE_INDEX_ARRAYS})
    except QGInputError:
        raise
    except Exception as exc:
        raise QGInputError(f"{where}/index", f"the tile index cannot be read ({type(exc).__name__}: {exc})") from None
    problem = tree.check()
    if problem is None and tree.n_tiles != int(attrs.get("n_tiles", -1)):
        problem = f"{tree.n_tiles} kd leaves but n_tiles = {attrs.get('n_tiles')}"
    if problem is None and (len(index) != tree.n_tiles or not np.array_equal(index.count, tree.tile_counts)):
        problem = "per-tile counts disagree with the kd-tree"
    if problem is None and int(index.count.sum()) != int(attrs.get("n_gaussians", -1)):
        problem = "tile counts do not add up to n_gaussians"
    if problem:
        raise QGInputError(f"{where}/index", f"the tile index is damaged: {problem}")
    return TileStore(where, attrs, tree, index, root, loc)
