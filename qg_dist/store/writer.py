"""Streaming import: SCENE -> STORE.zarr (the tile store of :mod:`qg_dist.store.schema`).

Two passes over the scene's blocks (``iter_scene_blocks``), never the whole scene in memory:

1. *plan*: collect the centres and the half widths of their 3-sigma boxes (24 bytes per Gaussian) and
   build the kd-tree (``build_kdtree`` with extents: split axes that cut few splats); write the plan (root
   attributes with ``complete: false``, the kd arrays) into ``STORE.zarr.partial/``.
2. *tiles*: route each block's Gaussians to their leaves (``KdTree.route``), append them to per-tile
   buffers, and write whole chunks as they fill; a tile's group gets ``complete: true`` once its last row
   is written. The owner / row of every input vertex and the per-tile bounds are gathered on the way.

Then the per-tile index, the root ``complete: true``, consolidated metadata (once), and the rename
``STORE.zarr.partial -> STORE.zarr``. An interrupted import leaves only the ``.partial`` store (never one
that looks complete); re-running with the same scene, labels and K resumes it: the plan is reused and
complete tiles are not rewritten (pass 2 still reads the scene, to route the others). Anything else in
the way (another scene, another K, a different schema version) is removed and the import restarts.

Notes: memory is the centres and extents in pass 1 (24 N bytes + 4 N for the index, 2.8 GB at 10^8), then one
block (x2 while it is regrouped by tile) plus the tile buffers, held below ``buffer_bytes`` (a buffer is
flushed as soon as it holds whole chunks; past the budget every buffer is flushed, partial chunks
included, which zarr completes by read-modify-write). Time: two reads of the scene, O(N log(N/K)) for
the tree, O(N depth) to route.
"""

from __future__ import annotations

import os
import time
import warnings
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qg_dist.errors import QGInputError
from qg_dist.scene.model import GaussianScene
from qg_dist.store import schema
from qg_dist.store.kdtree import KdTree, build_kdtree
from qg_dist.store.location import Location, parse_location
from qg_dist.store.tile import GHOST_SIGMAS, StatsAccumulator, ghost_pairs, group_by_tile

DEFAULT_BLOCK = 1 << 20
DEFAULT_BUFFER_BYTES = 256 << 20

ProgressFn = Callable[[str, int], None]  # (stage "plan" | "tiles", rows just processed)


@dataclass
class ImportResult:
    url: str
    n_gaussians: int
    n_tiles: int
    max_per_tile: int
    status: str  # "written" | "resumed" | "up to date"
    resumed_tiles: int  # tiles found complete from an interrupted run and not rewritten
    seconds: float


# ---------------------------------------------------------------------------------------------------------
# inputs
# ---------------------------------------------------------------------------------------------------------


def _file_fingerprint(path: str) -> dict:
    st = os.stat(path)
    return {"path": os.path.abspath(path), "size": int(st.st_size), "mtime_ns": int(st.st_mtime_ns)}


def _crc(arrays) -> int:
    c = 0
    for a in arrays:
        c = zlib.crc32(np.ascontiguousarray(a).view(np.uint8).reshape(-1), c)
    return c


class _Source:
    """The scene, as blocks in file order."""

    def __init__(self, source: str | os.PathLike | GaussianScene, block_size: int):
        if block_size < 1:
            raise QGInputError(None, f"block size must be >= 1, got {block_size}")
        self.block_size = int(block_size)
        if isinstance(source, GaussianScene):
            self.scene, self.path = source, None
            self.n = len(source)
            self.fingerprint = {"memory_crc32": _crc([source.positions, source.scales, source.quats,
                                                      source.opacity, source.sh]), "n": self.n}
            return
        from qg_dist.scene.io import sniff_format

        self.scene, self.path = None, os.fspath(source)
        fmt = sniff_format(self.path)  # QGInputError for a missing / unknown file
        self.n = None
        if fmt == "ply":
            from qg_dist.scene.ply_read import read_ply_header

            self.n = int(read_ply_header(self.path).n_vertices)
        self.fingerprint = _file_fingerprint(self.path)

    def blocks(self) -> Iterator[tuple[int, GaussianScene]]:
        if self.scene is not None:
            from qg_dist.scene.validate import validate_scene

            for lo in range(0, len(self.scene), self.block_size):
                block = self.scene.subset(slice(lo, lo + self.block_size))
                validate_scene(block, None, first_index=lo)
                yield lo, block
            return
        from qg_dist.scene.io import iter_scene_blocks

        yield from iter_scene_blocks(self.path, self.block_size)


class _Labels:
    def __init__(self, labels: str | os.PathLike | np.ndarray):
        if isinstance(labels, (str, os.PathLike)):
            from qg_dist.scene.labels import read_labels

            path = os.fspath(labels)
            arr = read_labels(path, mmap=True)
            self.where, self.fingerprint = path, _file_fingerprint(path)
        else:
            arr = np.asarray(labels)
            self.where, self.fingerprint = None, {"memory_crc32": _crc([arr]), "n": int(arr.size)}
        if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
            raise QGInputError(self.where, f"labels must be a 1-D integer array, got {arr.dtype} {arr.shape}")
        self.arr = arr

    def check(self, n: int) -> None:
        if self.arr.shape[0] != n:
            raise QGInputError(self.where, f"{self.arr.shape[0]} labels for a scene of {n} Gaussians")

    def block(self, lo: int, hi: int) -> np.ndarray:
        b = np.asarray(self.arr[lo:hi])
        if b.size and (b.min() < -1 or b.max() > np.iinfo(np.int32).max):
            raise QGInputError(self.where, "labels must be -1 (background) or a non-negative int32 id")
        return b.astype(np.int32)


# ---------------------------------------------------------------------------------------------------------
# zarr helpers
# ---------------------------------------------------------------------------------------------------------


def _open_group(loc: Location, mode: str):
    import zarr

    return zarr.open_group(loc.zarr_store(read_only=mode == "r"), mode=mode, zarr_format=3)


def read_root_attrs(loc: Location) -> dict | None:
    """The store description of the hierarchy at ``loc`` (None when it has none)."""
    import json

    try:
        if loc.fs is None:
            meta = json.loads(Path(loc.path, "zarr.json").read_text())
        else:
            meta = json.loads(loc.fs.cat_file(f"{loc.path}/zarr.json"))
    except (OSError, ValueError):
        return None
    attrs = meta.get("attributes", {}) if isinstance(meta, dict) else {}
    d = attrs.get(schema.ROOT_ATTR)
    return d if isinstance(d, dict) else None


def _write_small(group, name: str, data: np.ndarray, fill=0) -> None:
    data = np.ascontiguousarray(data)
    group.create_array(name, shape=data.shape, dtype=data.dtype, chunks=tuple(max(1, s) for s in data.shape),
                       compressors=schema.compressors(), fill_value=fill, overwrite=True)[...] = data


def _consolidate(loc: Location) -> None:
    import zarr

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "consolidated metadata is not part of the v3 spec": known
        zarr.consolidate_metadata(loc.zarr_store(read_only=False))


# ---------------------------------------------------------------------------------------------------------
# pass 1: the plan
# ---------------------------------------------------------------------------------------------------------


def _collect_centres(src: _Source, progress: ProgressFn | None):
    """(positions [N, 3] float32, [N, 4] float32 3-sigma half extents and largest sigma, source index [N],
    description of the columns) from one pass over the blocks."""
    from qg_dist.store.tile import sigma3_half_extents

    parts: list[tuple[np.ndarray, np.ndarray]] = []
    known = src.n is not None
    pos = np.empty((src.n, 3), np.float32) if known else None
    ext = np.empty((src.n, 4), np.float32) if known else None  # 3-sigma half extents, max log scale
    n = 0
    first: GaussianScene | None = None
    for lo, block in src.blocks():
        if first is None:
            first = block
        b = len(block)
        e = np.empty((b, 4), np.float32)
        e[:, :3] = sigma3_half_extents(block.scales, block.quats)
        e[:, 3] = block.scales.max(axis=1)  # the largest log scale, exactly as pass 2 will see it
        if known:
            if lo + b > pos.shape[0]:
                raise QGInputError(src.path, "holds more vertices than its header says")
            pos[lo: lo + b] = block.positions
            ext[lo: lo + b] = e
        else:
            parts.append((np.ascontiguousarray(block.positions, np.float32), e))
        n = lo + b
        if progress:
            progress("plan", b)
    if first is None or n == 0:
        raise QGInputError(src.path, "scene has no Gaussians: nothing to tile")
    if known:
        pos, ext = pos[:n], ext[:n]
    else:
        pos = np.concatenate([p for p, _ in parts])
        ext = np.concatenate([e for _, e in parts])
    idx = np.arange(n, dtype=np.int32 if n < 2**31 else np.int64)
    columns = {
        "sh_coeffs": int(first.sh.shape[1]),
        "sh_degree": int(first.sh_degree),
        "has_normals": first.normals is not None,
        "extra": sorted(first.extra),
    }
    return pos, ext, idx, columns


def _count_ghosts(tree: KdTree, pos: np.ndarray, max_log_scale: np.ndarray, idx: np.ndarray,
                  chunk: int = 1 << 20) -> np.ndarray:
    """[T] ghost copies each tile will hold (pass 1, on the centres in the tree's row order; the same
    arithmetic as ``tile.ghost_pairs`` in pass 2, so the counts agree exactly)."""
    counts = np.zeros(tree.n_tiles, np.int64)
    for lo in range(0, pos.shape[0], chunk):
        p = pos[lo: lo + chunk]
        i = idx[lo: lo + chunk].astype(np.int64)
        owner = tree.route(p, i)
        _rows, tiles = ghost_pairs(tree, p, max_log_scale[lo: lo + chunk, None], i, owner)
        counts += np.bincount(tiles, minlength=tree.n_tiles)
    return counts


def _chunk_rows(max_count: int, n_tiles: int, rb: int, buffer_bytes: int) -> int:
    c = min(schema.DEFAULT_CHUNK_ROWS, 1 << max(0, int(max_count - 1).bit_length()))
    while c > 4096 and n_tiles * c * rb > buffer_bytes:
        c //= 2
    return max(1, c)


# ---------------------------------------------------------------------------------------------------------
# pass 2: tiles
# ---------------------------------------------------------------------------------------------------------


class _TileWriter:
    """Per-target buffers and chunk-aligned writes. Target (t, 0): tile t's own rows (tiles/<t>/...);
    target (t, 1): its ghost copies (tiles/<t>/ghosts/...). A tile is complete once both are written."""

    def __init__(self, root, plan: dict, tree: KdTree, ghost_counts: np.ndarray, skip: set[int]):
        self.root = root
        self.plan = plan
        self.chunk = int(plan["chunk_rows"])
        self.n_tiles = tree.n_tiles
        self.counts = {}
        self.skip = skip
        self.written: dict[tuple[int, int], int] = {}
        self.buffers: dict[tuple[int, int], list[dict[str, np.ndarray]]] = {}
        self.buffered_rows: dict[tuple[int, int], int] = {}
        self.buffered_bytes = 0
        self.arrays: dict[tuple[int, int], dict] = {}
        self.groups: dict[int, object] = {}
        self.open_targets: dict[int, int] = {}
        own = tree.tile_counts
        tiles_g = root.require_group("tiles")
        for t in range(tree.n_tiles):
            self.counts[(t, 0)] = int(own[t])
            self.counts[(t, 1)] = int(ghost_counts[t])
            if t not in skip:
                self._create(tiles_g, t)

    def _columns(self, kind: int) -> dict[str, tuple[str, object, tuple]]:
        k = int(self.plan["sh_coeffs"])
        shapes = {"positions": (3,), "scales": (3,), "quats": (4,), "opacity": (), "sh": (k, 3), "source_index": ()}
        cols = {name: (*schema.TILE_COLUMNS[name], shapes[name]) for name in shapes}
        if kind == 1:
            return cols
        if self.plan["has_labels"]:
            cols["labels"] = (*schema.OPTIONAL_COLUMNS["labels"], ())
        if self.plan["has_normals"]:
            cols["normals"] = (*schema.OPTIONAL_COLUMNS["normals"], (3,))
        for name in self.plan["extra"]:
            cols[f"extra/{name}"] = ("float32", schema.FLOAT_FILL, ())
        cols["shared"] = ("uint8", schema.SHARED_FILL, ())
        return cols

    def _create(self, tiles_g, t: int) -> None:
        g = tiles_g.create_group(str(t), overwrite=True,
                                 attributes={"id": t, "count": self.counts[(t, 0)], "complete": False})
        self.groups[t] = g
        self.open_targets[t] = 0
        for kind, grp in ((0, g), (1, g.create_group("ghosts"))):
            n = self.counts[(t, kind)]
            rows = max(1, min(self.chunk, n))
            arrays = {}
            for name, (dtype, fill, trail) in self._columns(kind).items():
                where = grp
                if "/" in name:
                    sub, leaf = name.split("/")
                    where = grp.require_group(sub)
                else:
                    leaf = name
                arrays[name] = where.create_array(leaf, shape=(n, *trail), dtype=dtype, chunks=(rows, *trail),
                                                  compressors=schema.compressors(), fill_value=fill, overwrite=True)
            self.arrays[(t, kind)] = arrays
            self.written[(t, kind)] = 0
            self.buffered_rows[(t, kind)] = 0
            if n:
                self.open_targets[t] += 1
        if self.open_targets[t] == 0:  # nothing to write (cannot happen for own rows; kept for safety)
            self._complete(t)

    def _complete(self, t: int) -> None:
        self.groups.pop(t).update_attributes({"complete": True})

    def add(self, key: tuple[int, int], cols: dict[str, np.ndarray]) -> None:
        t = key[0]
        if t in self.skip:
            return
        self.buffers.setdefault(key, []).append(cols)
        self.buffered_rows[key] += len(cols["source_index"])
        self.buffered_bytes += sum(a.nbytes for a in cols.values())
        done = self.written[key] + self.buffered_rows[key] == self.counts[key]
        if done or self.buffered_rows[key] >= self.chunk:
            self.flush(key, full=done)
        if done:
            self.open_targets[t] -= 1
            if self.open_targets[t] == 0:
                self._complete(t)

    def flush(self, key: tuple[int, int], *, full: bool) -> None:
        parts = self.buffers.pop(key, [])
        if not parts:
            return
        cols = {k: np.concatenate([p[k] for p in parts]) if len(parts) > 1 else parts[0][k] for k in parts[0]}
        total = len(cols["source_index"])
        m = total if full else (total // self.chunk) * self.chunk
        off = self.written[key]
        if m:
            _write_rows(self.arrays[key], off, {k: v[:m] for k, v in cols.items()})
        self.written[key] += m
        self.buffered_rows[key] = total - m
        self.buffered_bytes -= sum(a.nbytes for a in cols.values())
        if m < total:
            rest = {k: v[m:].copy() for k, v in cols.items()}
            self.buffers[key] = [rest]
            self.buffered_bytes += sum(a.nbytes for a in rest.values())

    def flush_over_budget(self, budget: int) -> None:
        if self.buffered_bytes <= budget:
            return
        for key in sorted(self.buffers, key=lambda k: -self.buffered_rows[k]):
            self.flush(key, full=True)
            if self.buffered_bytes <= budget // 2:
                break

    def unfinished(self) -> list[int]:
        return sorted({t for (t, _k), n in self.counts.items() if t not in self.skip and self.written[(t, _k)] != n})


def _write_rows(arrays: dict, off: int, cols: dict[str, np.ndarray]) -> None:
    """Write rows [off, off + n) of every column of one tile (a function of its own: tests interrupt it)."""
    n = len(cols["source_index"])
    for name, data in cols.items():
        arrays[name][off: off + n] = data


def _tile_columns(block: GaussianScene, src_idx: np.ndarray, labels: np.ndarray | None, shared: np.ndarray,
                  plan: dict) -> dict[str, np.ndarray]:
    cols = {
        "positions": block.positions, "scales": block.scales, "quats": block.quats, "opacity": block.opacity,
        "sh": block.sh, "source_index": src_idx,
    }
    if plan["has_labels"]:
        cols["labels"] = labels
    if plan["has_normals"]:
        if block.normals is None:
            raise QGInputError(None, "some blocks of the scene have normals and others not")
        cols["normals"] = block.normals
    for name in plan["extra"]:
        cols[f"extra/{name}"] = block.extra[name]
    cols["shared"] = shared
    return cols


# ---------------------------------------------------------------------------------------------------------
# the import
# ---------------------------------------------------------------------------------------------------------


def _wanted(src: _Source, labels: _Labels | None, k: int) -> dict:
    return {"source": src.fingerprint, "labels_source": None if labels is None else labels.fingerprint,
            "max_per_tile": int(k)}


def _same_plan(attrs: dict | None, want: dict) -> bool:
    return (attrs is not None and attrs.get("format") == schema.FORMAT and attrs.get("version") == schema.VERSION
            and all(attrs.get(k) == v for k, v in want.items()))


def _load_tree(root) -> KdTree:
    idx = root["index"]
    return KdTree.from_arrays({k: idx[k][...] for k in schema.KD_ARRAYS})


def _complete_tiles(root, n_tiles: int) -> set[int]:
    done = set()
    if "tiles" not in root:
        return done
    for t in range(n_tiles):
        try:
            if root[schema.tile_group(t)].attrs.get("complete") is True:
                done.add(t)
        except KeyError:
            pass
    return done


def import_scene(
    source: str | os.PathLike | GaussianScene,
    out: str | os.PathLike,
    *,
    max_per_tile: int = schema.DEFAULT_MAX_PER_TILE,
    labels: str | os.PathLike | np.ndarray | None = None,
    block_size: int = DEFAULT_BLOCK,
    buffer_bytes: int = DEFAULT_BUFFER_BYTES,
    storage_options: dict | None = None,
    overwrite: bool = False,
    progress: ProgressFn | None = None,
) -> ImportResult:
    """Tile ``source`` (a scene file, or a scene in memory) into the store ``out`` (path or fsspec URL).

    Atomic and resumable (module docstring). ``out`` existing and complete for the same inputs: nothing
    to do ("up to date"); existing otherwise: QGInputError unless ``overwrite``.
    """
    t0 = time.perf_counter()
    if int(max_per_tile) < 1:
        raise QGInputError(None, f"--max-per-tile must be >= 1, got {max_per_tile}")
    k = int(max_per_tile)
    final = parse_location(out, storage_options)
    src = _Source(source, block_size)
    lab = None if labels is None else _Labels(labels)
    want = _wanted(src, lab, k)

    in_place = not final.can_rename
    partial = final if in_place else final.with_suffix(schema.PARTIAL_SUFFIX)
    if final.exists():
        attrs = read_root_attrs(final)
        complete = bool(attrs and attrs.get("complete"))
        if complete and not overwrite:
            if _same_plan(attrs, want):
                return ImportResult(final.url, int(attrs["n_gaussians"]), int(attrs["n_tiles"]), k,
                                    "up to date", 0, time.perf_counter() - t0)
            raise QGInputError(final.url, "already exists (pass --overwrite to replace it)")
        if not in_place and not overwrite:
            raise QGInputError(final.url, "already exists (pass --overwrite to replace it)")
        if in_place and complete:  # overwrite of a complete in-place store: start over
            final.remove()
    elif final.any_exists() and (not in_place or not partial.exists()):
        raise QGInputError(final.url, "already exists and is not a tile store (remove it first)")

    # ---- plan: resume it or make it
    root, tree, plan = None, None, None
    if partial.exists():
        attrs = read_root_attrs(partial)
        if _same_plan(attrs, want) and attrs.get("stage") == "tiles":
            try:
                root = _open_group(partial, "r+")
                tree = _load_tree(root)
                ghost_counts = np.asarray(root["index"]["tile_ghost_count"][...], np.int64)
                plan = attrs
            except Exception:  # unreadable plan: start over
                root = tree = plan = None
    if plan is None:
        partial.remove()
        pos, ext, idx, columns = _collect_centres(src, progress)
        n = pos.shape[0]
        if lab is not None:
            lab.check(n)
        tree = build_kdtree(pos, k, extents=ext, index=idx, overwrite=True)
        ghost_counts = _count_ghosts(tree, pos, ext[:, 3], idx)
        del pos, ext, idx
        rb = schema.row_bytes(columns["sh_coeffs"], labels=lab is not None, normals=columns["has_normals"],
                              n_extra=len(columns["extra"]))
        plan = {
            "format": schema.FORMAT, "version": schema.VERSION, "complete": False, "stage": "plan",
            "n_gaussians": int(n), "n_tiles": tree.n_tiles, **want, **columns,
            "has_labels": lab is not None,
            "chunk_rows": _chunk_rows(int(tree.tile_counts.max()), tree.n_tiles, rb, buffer_bytes),
            "kd_depth": tree.depth, "ghost_sigmas": GHOST_SIGMAS,
            "bounds": "tile_bounds_*: union of the exact axis-aligned boxes of the 3-sigma ellipsoids",
        }
        root = _open_group(partial, "w")
        root.update_attributes({schema.ROOT_ATTR: plan})
        ig = root.require_group("index")
        for name, arr in tree.to_arrays().items():
            _write_small(ig, name, arr)
        _write_small(ig, "tile_ghost_count", ghost_counts)
        plan = {**plan, "stage": "tiles"}
        root.update_attributes({schema.ROOT_ATTR: plan})
    elif lab is not None:
        lab.check(int(plan["n_gaussians"]))

    n = int(plan["n_gaussians"])
    n_tiles = tree.n_tiles
    skip = _complete_tiles(root, n_tiles)
    resumed = len(skip)
    writer = _TileWriter(root, plan, tree, ghost_counts, skip)
    ig = root.require_group("index")
    owner_a = ig.create_array("owner", shape=(n,), dtype="int32", chunks=(min(n, schema.INDEX_CHUNK_ROWS),),
                              compressors=schema.compressors(), fill_value=-1, overwrite=True)
    row_a = ig.create_array("row", shape=(n,), dtype="int32", chunks=(min(n, schema.INDEX_CHUNK_ROWS),),
                            compressors=schema.compressors(), fill_value=-1, overwrite=True)
    stats = StatsAccumulator(n_tiles)
    seen = np.zeros(n_tiles, np.int64)
    g_seen = np.zeros(n_tiles, np.int64)
    rows_done = 0

    # ---- pass 2
    for lo, block in src.blocks():
        b = len(block)
        if lo + b > n:
            raise QGInputError(src.path, "the scene changed during the import (more vertices than in pass 1)")
        src_idx = np.arange(lo, lo + b, dtype=np.int64)
        owner = tree.route(block.positions, src_idx)
        order, tiles, starts = group_by_tile(owner, n_tiles)
        counts = np.diff(starts)
        sblock = block.subset(order)
        stats.add_sorted(tiles, starts[:-1], sblock)
        ranks = np.arange(b) - np.repeat(starts[:-1], counts) + np.repeat(seen[tiles], counts)
        row = np.empty(b, np.int32)
        row[order] = ranks
        owner_a[lo: lo + b] = owner
        row_a[lo: lo + b] = row
        lab_b = None if lab is None else lab.block(lo, lo + b)[order]
        g_rows, g_tiles = ghost_pairs(tree, block.positions, block.scales, src_idx, owner)
        shared = np.zeros(b, np.uint8)
        shared[g_rows] = 1
        stats.add_ghosts(g_tiles, block.positions[g_rows], block.scales[g_rows])
        cols = _tile_columns(sblock, src_idx[order], lab_b, shared[order], plan)
        for j, t in enumerate(tiles):
            s, e = int(starts[j]), int(starts[j + 1])
            seen[t] += e - s
            if seen[t] > writer.counts[(int(t), 0)]:
                raise QGInputError(src.path, "the scene changed during the import (tile counts differ from pass 1)")
            writer.add((int(t), 0), {name: np.array(v[s:e]) for name, v in cols.items()})
        if len(g_rows):
            g_order = np.lexsort((g_rows, g_tiles))
            g_rows, g_tiles = g_rows[g_order], g_tiles[g_order]
            gb = block.subset(g_rows)
            gcols = {"positions": gb.positions, "scales": gb.scales, "quats": gb.quats, "opacity": gb.opacity,
                     "sh": gb.sh, "source_index": src_idx[g_rows]}
            cuts = np.flatnonzero(np.diff(g_tiles)) + 1
            for s, e in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(g_tiles)]])):
                t = int(g_tiles[s])
                g_seen[t] += e - s
                if g_seen[t] > writer.counts[(t, 1)]:
                    raise QGInputError(src.path, "the scene changed during the import (ghost counts differ)")
                writer.add((t, 1), {name: np.array(v[s:e]) for name, v in gcols.items()})
        writer.flush_over_budget(buffer_bytes)
        rows_done = lo + b
        if progress:
            progress("tiles", b)
        del sblock, cols, block
    if rows_done != n or np.any(seen != tree.tile_counts) or np.any(g_seen != ghost_counts):
        raise QGInputError(src.path, f"the scene changed during the import ({rows_done} vertices, expected {n})")
    for key in list(writer.buffers):  # nothing should be left; flush defensively
        writer.flush(key, full=True)
    incomplete = writer.unfinished()
    if incomplete:
        raise RuntimeError(f"tiles {incomplete[:5]} were not fully written")

    # ---- finish: index, marker, consolidation, rename
    ig = root.require_group("index")
    for name, arr in stats.index(tree).to_arrays().items():
        _write_small(ig, name, arr)
    done = {**plan, "complete": True, "stage": "complete"}
    root.update_attributes({schema.ROOT_ATTR: done})
    _consolidate(partial)
    if not in_place:
        if final.any_exists():
            old = final.with_suffix(f".old-{os.getpid()}")
            final.rename_to(old)
            partial.rename_to(final)
            old.remove()
        else:
            partial.rename_to(final)
    return ImportResult(final.url, n, n_tiles, k, "resumed" if resumed else "written", resumed,
                        time.perf_counter() - t0)
