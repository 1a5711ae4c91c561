"""The tasks of an import, one part (kd subtree) at a time, and the owner/row index.

Each is a pure function of a small picklable job, so the local executor runs them in turn and the Ray
executor runs them as tasks (:mod:`qg_dist.store.executors`); each saves what it made in the spill, so a
re-run after an interruption skips what is done:

- ``build_part``: the part's keys (centres, 3-sigma extents, largest log scale, source index) ->
  ``build_kdtree`` on its own rows, root cell = the part's cell (so the subtree is exactly what one
  in-memory build of those rows gives) -> how many ghost copies each of its tiles will hold (its own rows'
  and its ghost candidates' reach, ``tile.ghost_pairs``). Saved as ``parts/<id>/tree.npz``.
- ``write_part``: one pass over the part's rows in source order -> its tiles (own rows, ``shared`` flags,
  ghost copies, rows in source order; ``TileWriter``), their index entries (``StatsAccumulator``) and the
  (source_index, tile, row) of every own row (``parts/<id>/index/``). Saved as ``parts/<id>/result.npz``.
- ``write_index``: a range of whole chunks of ``index/owner`` and ``index/row``, merged from the parts'
  (source_index, tile, row) records (each part's are sorted by source index, so a range is one slice of
  each part's records).

Notes (memory of a task): ``build_part`` holds 36 bytes per owned row plus 24 per ghost candidate (the
build partitions them in place); ``write_part`` one block of rows (about ``block_rows``), its regrouped
copy and the tile buffers (``buffer_bytes``); ``write_index`` 24 bytes per row of its range.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from qg_dist.scene.label_bounds import LabelBounds
from qg_dist.scene.model import GaussianScene
from qg_dist.store import schema
from qg_dist.store.kdtree import KdTree, build_kdtree
from qg_dist.store.partition import PartRows
from qg_dist.store.spill import INDEX_DTYPE, Rows, SpillStore, iter_index, part_dir, run_name, take_records
from qg_dist.store.extents import FastStats
from qg_dist.store.tile import ghost_pairs, group_by_tile
from qg_dist.store.tile_writer import TileWriter

GHOST_CHUNK = 1 << 20  # rows routed at once when counting ghosts
SLICE_ROWS = 1 << 18  # rows of a block written at once (bounds the regrouped copies)


@dataclass
class BuildJob:
    part: int
    rows: PartRows
    cell: tuple[np.ndarray, np.ndarray]
    own: int  # rows the part owns
    max_per_tile: int
    spill: SpillStore
    keys: np.ndarray | None = None  # KEY_DTYPE of every row, when the driver already holds them (a full sample)


def _part_keys(job: BuildJob):
    """(positions [n, 3] f32, extents [n, 4] f32 = 3-sigma half widths + largest log scale, source index [n]
    i64) of the owned rows, and (positions, largest log scale, source index) of the ghost candidates."""
    n = int(job.own)
    pos = np.empty((n, 3), np.float32)
    ext = np.empty((n, 4), np.float32)
    idx = np.empty(n, np.int64)
    cand: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    k = 0
    blocks = [Rows(job.keys, None)] if job.keys is not None else job.rows.blocks(keys_only=True)
    for rows in blocks:
        key = rows.key
        own = key["own"] == 1
        o = take_records(key, np.flatnonzero(own))
        m = len(o)
        if k + m > n:
            raise RuntimeError(f"part {job.part} holds more than the {n} owned rows it was planned with")
        pos[k:k + m] = o["positions"]
        ext[k:k + m, :3] = o["extent"]
        ext[k:k + m, 3] = o["max_log_scale"]
        idx[k:k + m] = o["source_index"]
        k += m
        if m < len(key):
            c = take_records(key, np.flatnonzero(~own))
            cand.append((np.ascontiguousarray(c["positions"]), np.ascontiguousarray(c["max_log_scale"]),
                         np.ascontiguousarray(c["source_index"])))
    if k != n:
        raise RuntimeError(f"part {job.part} holds {k} owned rows, planned {n}")
    cands = tuple(np.concatenate([c[j] for c in cand]) for j in range(3)) if cand else None
    return pos, ext, idx, cands


def count_ghosts(tree: KdTree, pos: np.ndarray, max_log: np.ndarray, idx: np.ndarray, owned: bool) -> np.ndarray:
    """[T] ghost copies the rows (centres ``pos``, largest log scales ``max_log``, source ``idx``) put in
    each tile of ``tree``; ``owned``: the rows belong to the tree's tiles (their own tile is not a ghost)."""
    counts = np.zeros(tree.n_tiles, np.int64)
    for lo in range(0, len(pos), GHOST_CHUNK):
        p, i = pos[lo:lo + GHOST_CHUNK], idx[lo:lo + GHOST_CHUNK]
        owner = tree.route(p, i) if owned else np.full(len(p), -1, np.int32)
        _rows, tiles = ghost_pairs(tree, p, max_log[lo:lo + GHOST_CHUNK, None], i, owner)
        counts += np.bincount(tiles, minlength=tree.n_tiles)
    return counts


def build_part(job: BuildJob) -> dict[str, np.ndarray]:
    """The part's subtree arrays (``KdTree.to_arrays``) and ``ghost_count`` [T] (see the module docstring)."""
    saved = job.spill.load_arrays(f"{part_dir(job.part)}/tree.npz")
    if saved is not None:
        return saved
    pos, ext, idx, cand = _part_keys(job)
    tree = build_kdtree(pos, job.max_per_tile, extents=ext, index=idx, overwrite=True, cell=job.cell)
    ghosts = count_ghosts(tree, pos, ext[:, 3], idx, owned=True)
    del pos, ext, idx
    if cand is not None:
        ghosts += count_ghosts(tree, *cand, owned=False)
    out = {**tree.to_arrays(), "ghost_count": ghosts}
    job.spill.save_arrays(f"{part_dir(job.part)}/tree.npz", out)
    return out


@dataclass
class WriteJob:
    part: int
    rows: PartRows
    tree: dict[str, np.ndarray]  # the part's subtree (build_part)
    ghost_count: np.ndarray  # [T] of the subtree
    tile_offset: int  # global id of the subtree's tile 0
    store_url: str
    storage_options: dict | None
    plan: dict  # the root description (columns)
    chunk_rows: int
    buffer_bytes: int
    spill: SpillStore
    n_gaussians: int
    skip: set[int] = field(default_factory=set)  # global ids of tiles already complete


def _open_root(url: str, storage_options: dict | None):
    import zarr

    from qg_dist.store.location import parse_location

    return zarr.open_group(parse_location(url, storage_options).zarr_store(read_only=False), mode="r+", zarr_format=3)


def _tile_columns(rows: Rows, shared: np.ndarray, plan: dict) -> dict[str, np.ndarray]:
    """The tile arrays' columns of owned rows (contiguous copies of the record fields)."""
    k, b = rows.key, rows.body
    cols = {"positions": k["positions"], "scales": b["scales"], "quats": b["quats"], "opacity": b["opacity"],
            "sh": b["sh"], "source_index": k["source_index"]}
    if plan["has_labels"]:
        cols["labels"] = b["labels"]
    if plan["has_normals"]:
        cols["normals"] = b["normals"]
    for name in plan["extra"]:
        cols[f"extra/{name}"] = b[f"extra/{name}"]
    cols["shared"] = shared
    return {name: np.ascontiguousarray(v) for name, v in cols.items()}


def _ghost_columns(rows: Rows, plan: dict) -> dict[str, np.ndarray]:
    k, b = rows.key, rows.body
    cols = {"positions": k["positions"], "scales": b["scales"], "quats": b["quats"], "opacity": b["opacity"],
            "sh": b["sh"], "source_index": k["source_index"]}
    if plan.get("ghost_labels"):  # the ghosts' own labels: a label render never looks up their owners
        cols["labels"] = b["labels"]
    return {name: np.ascontiguousarray(v) for name, v in cols.items()}


def _scene(rows: Rows) -> GaussianScene:
    """positions / scales / quats of the rows as a scene (what StatsAccumulator reads)."""
    b = rows.body
    return GaussianScene(np.ascontiguousarray(rows.key["positions"]), np.ascontiguousarray(b["scales"]),
                         np.ascontiguousarray(b["quats"]), np.ascontiguousarray(b["opacity"]),
                         np.ascontiguousarray(b["sh"][:, :1]))


class _PartPass:
    """State of ``write_part`` over the blocks of one part."""

    def __init__(self, job: WriteJob):
        self.job = job
        self.tree = KdTree.from_arrays(job.tree)
        t = self.tree.n_tiles
        self.off = int(job.tile_offset)
        self.own_counts = self.tree.tile_counts
        self.ghost_counts = np.asarray(job.ghost_count, np.int64)
        counts = {self.off + i: (int(self.own_counts[i]), int(self.ghost_counts[i])) for i in range(t)}
        self.writer = TileWriter(_open_root(job.store_url, job.storage_options), job.plan, counts, job.skip,
                                 job.chunk_rows)
        self.stats = FastStats(t)
        self.seen = np.zeros(t, np.int64)
        self.g_seen = np.zeros(t, np.int64)
        self.index_seq = 0
        n_chunks = -(-int(job.n_gaussians) // schema.INDEX_CHUNK_ROWS)
        self.hist = np.zeros(n_chunks, np.int64)  # own rows per chunk of index/owner
        self.instances = LabelBounds.empty()  # each instance's centre box and largest scale (labelled scenes)

    def block(self, rows: Rows) -> None:
        key = rows.key
        own = key["own"] == 1
        oi = np.flatnonzero(own)
        src = key["source_index"]
        owner = np.full(len(key), -1, np.int32)
        owner[oi] = self.tree.route(key["positions"][oi], src[oi])
        g_rows, g_tiles = ghost_pairs(self.tree, key["positions"], key["max_log_scale"][:, None], src, owner)
        shared = key["shared_out"] == 1
        shared[g_rows] = True
        self._own_rows(rows.take(oi), owner[oi], shared[oi])
        self._ghost_rows(rows, g_rows, g_tiles)

    def _own_rows(self, rows: Rows, tile: np.ndarray, shared: np.ndarray) -> None:
        b = len(rows)
        if not b:  # a slice of ghost candidates only
            return
        order, tiles, starts = group_by_tile(tile, self.tree.n_tiles)
        counts = np.diff(starts)
        srows = rows.take(order)
        self.stats.add_sorted(tiles, starts[:-1], _scene(srows))
        ranks = np.arange(b) - np.repeat(starts[:-1], counts) + np.repeat(self.seen[tiles], counts)
        self.seen[tiles] += counts
        if np.any(self.seen > self.own_counts):
            raise RuntimeError(f"part {self.job.part}: more rows in a tile than its subtree counted")
        rec = np.empty(b, INDEX_DTYPE)
        src = rows.key["source_index"]
        rec["source_index"] = src
        rec["tile"] = tile + self.off
        rec["row"][order] = ranks
        self.job.spill.write(f"{part_dir(self.job.part)}/index/{run_name(self.index_seq)}", memoryview(rec).cast("B"))
        self.index_seq += 1
        self.hist += np.bincount(src // schema.INDEX_CHUNK_ROWS, minlength=len(self.hist))
        cols = _tile_columns(srows, shared[order].astype(np.uint8), self.job.plan)
        if "labels" in cols:
            self.instances = LabelBounds.merge(
                [self.instances, LabelBounds.of_rows(cols["labels"], cols["positions"], cols["scales"])])
        for j, t in enumerate(tiles):
            s, e = int(starts[j]), int(starts[j + 1])
            self.writer.add((self.off + int(t), 0), {name: v[s:e] for name, v in cols.items()})

    def _ghost_rows(self, rows: Rows, g_rows: np.ndarray, g_tiles: np.ndarray) -> None:
        if not len(g_rows):
            return
        g_order = np.lexsort((g_rows, g_tiles))
        g_rows, g_tiles = g_rows[g_order], g_tiles[g_order]
        grows = rows.take(g_rows)
        self.stats.add_ghosts(g_tiles, grows.key["positions"], grows.body["scales"])
        cols = _ghost_columns(grows, self.job.plan)
        cuts = np.flatnonzero(np.diff(g_tiles)) + 1
        for s, e in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(g_tiles)]])):
            t = int(g_tiles[s])
            self.g_seen[t] += e - s
            self.writer.add((self.off + t, 1), {name: v[s:e] for name, v in cols.items()})

    def finish(self) -> dict[str, np.ndarray]:
        if np.any(self.seen != self.own_counts) or np.any(self.g_seen != self.ghost_counts):
            raise RuntimeError(f"part {self.job.part}: rows or ghost copies differ from what its subtree planned "
                               "(did the scene change during the import?)")
        left = self.writer.unfinished()
        if left:
            raise RuntimeError(f"tiles {left[:5]} were not fully written")
        s = self.stats
        return {"centre_lo": s.centre_lo, "centre_hi": s.centre_hi, "bounds_lo": s.bounds_lo, "bounds_hi": s.bounds_hi,
                "max_scale": s.max_scale, "ghost_count": s.ghost_count, "draw_lo": s.draw_lo, "draw_hi": s.draw_hi,
                "draw_max_scale": s.draw_max_scale, "hist": self.hist,
                **{f"instance_{k}": v for k, v in self.instances.to_arrays().items()}}


def write_part(job: WriteJob) -> dict[str, np.ndarray]:
    """Write the part's tiles; its per-tile index entries and ``hist`` (own rows per chunk of index/owner)."""
    rel = f"{part_dir(job.part)}/result.npz"
    saved = job.spill.load_arrays(rel)
    if saved is not None:
        return saved
    job.spill.remove(f"{part_dir(job.part)}/index")
    state = _PartPass(job)
    for rows in job.rows.blocks(extent=False):
        for s in range(0, len(rows), SLICE_ROWS):
            state.block(rows.take(slice(s, s + SLICE_ROWS)))
            state.writer.flush_over_budget(job.buffer_bytes)
    out = state.finish()
    job.spill.save_arrays(rel, out)
    return out


@dataclass
class IndexJob:
    lo: int  # first row (a multiple of schema.INDEX_CHUNK_ROWS)
    hi: int
    parts: list[tuple[int, int, int]]  # (part, first record, records) whose source indices fall in [lo, hi)
    store_url: str
    storage_options: dict | None
    spill: SpillStore


def write_index(job: IndexJob) -> int:
    """index/owner and index/row for rows [lo, hi); the number of rows written."""
    n = job.hi - job.lo
    owner = np.full(n, -1, np.int32)
    row = np.full(n, -1, np.int32)
    for part, start, count in job.parts:
        rec = iter_index(job.spill, part, start, count)
        i = rec["source_index"] - job.lo
        if len(i) and (i.min() < 0 or i.max() >= n):
            raise RuntimeError(f"part {part}: index records outside rows [{job.lo}, {job.hi})")
        owner[i] = rec["tile"]
        row[i] = rec["row"]
    if np.any(owner < 0):
        raise RuntimeError(f"rows {job.lo + int(np.argmax(owner < 0))}...: no tile owns them")
    ig = _open_root(job.store_url, job.storage_options)["index"]
    ig["owner"][job.lo:job.hi] = owner
    ig["row"][job.lo:job.hi] = row
    return n
