"""Writing tiles: per-tile buffers flushed as whole chunks, and the columns of a tile's rows.

``TileWriter`` owns the tile groups of one part of an import (``tiles/<id>/`` and ``tiles/<id>/ghosts/``)
and writes rows in the order they are added. A tile's group gets ``complete: true`` once its own rows
and its ghost copies are all written, which is what lets an interrupted import skip it.

Notes: memory is the buffered rows, held below the budget given to ``flush_over_budget`` (a buffer is
flushed as soon as it holds whole chunks; past the budget every buffer is flushed, partial chunks
included, which zarr completes by read-modify-write).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor, wait

import numpy as np

from qg_dist.store import schema


def chunk_rows(max_count: int, tiles_at_once: int, row_bytes: int, buffer_bytes: int) -> int:
    """Rows per chunk: ``schema.DEFAULT_CHUNK_ROWS``, fewer for small tiles (the next power of two above
    the largest) or when ``tiles_at_once`` buffers of one chunk each would pass ``buffer_bytes``."""
    c = min(schema.DEFAULT_CHUNK_ROWS, 1 << max(0, int(max_count - 1).bit_length()))
    while c > 4096 and tiles_at_once * c * row_bytes > buffer_bytes:
        c //= 2
    return max(1, c)


WRITE_THREADS = 4
_pool: ThreadPoolExecutor | None = None


def write_rows(arrays: dict, off: int, cols: dict[str, np.ndarray]) -> None:
    """Write rows [off, off + n) of every column of one tile, the columns at once on a small thread pool:
    each array's chunk is compressed and written while the others are (blosc and the file writes
    release the GIL). A function of its own: tests interrupt it."""
    global _pool
    if _pool is None:
        _pool = ThreadPoolExecutor(WRITE_THREADS, thread_name_prefix="qg-tile-write")
    n = len(cols["source_index"])
    futures = [_pool.submit(arrays[name].__setitem__, slice(off, off + n), data) for name, data in cols.items()]
    wait(futures)  # all of them, even when one failed: no write may land after the caller gave up
    for f in futures:
        f.result()


class TileWriter:
    """Buffers and chunk-aligned writes for a set of tiles. Target (t, 0): tile t's own rows (tiles/<t>/...);
    target (t, 1): its ghost copies (tiles/<t>/ghosts/...). ``counts[t] = (own rows, ghost rows)``;
    tiles in ``skip`` (complete already) are neither created nor written."""

    def __init__(self, root, plan: dict, counts: dict[int, tuple[int, int]], skip: set[int], chunk: int):
        self.root = root
        self.plan = plan
        self.chunk = int(chunk)
        self.skip = set(skip)
        self.counts: dict[tuple[int, int], int] = {}
        self.written: dict[tuple[int, int], int] = {}
        self.buffers: dict[tuple[int, int], list[dict[str, np.ndarray]]] = {}
        self.buffered_rows: dict[tuple[int, int], int] = {}
        self.buffered_bytes = 0
        self.arrays: dict[tuple[int, int], dict] = {}
        self.groups: dict[int, object] = {}
        self.open_targets: dict[int, int] = {}
        tiles_g = root.require_group("tiles")
        for t, (own, ghosts) in counts.items():
            self.counts[(t, 0)], self.counts[(t, 1)] = int(own), int(ghosts)
            if t not in self.skip:
                self._create(tiles_g, t)

    def _columns(self, kind: int) -> dict[str, tuple[str, object, tuple]]:
        k = int(self.plan["sh_coeffs"])
        shapes = {"positions": (3,), "scales": (3,), "quats": (4,), "opacity": (), "sh": (k, 3), "source_index": ()}
        cols = {name: (*schema.TILE_COLUMNS[name], shapes[name]) for name in shapes}
        if kind == 1:
            if self.plan.get("ghost_labels"):
                cols["labels"] = (*schema.OPTIONAL_COLUMNS["labels"], ())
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
                where, leaf = grp, name
                if "/" in name:
                    sub, leaf = name.split("/")
                    where = grp.require_group(sub)
                arrays[name] = where.create_array(leaf, shape=(n, *trail), dtype=dtype, chunks=(rows, *trail),
                                                  compressors=schema.compressors(), fill_value=fill, overwrite=True)
            self.arrays[(t, kind)] = arrays
            self.written[(t, kind)] = 0
            self.buffered_rows[(t, kind)] = 0
            if n:
                self.open_targets[t] += 1

    def _complete(self, t: int) -> None:
        self.groups.pop(t).update_attributes({"complete": True})

    def add(self, key: tuple[int, int], cols: dict[str, np.ndarray]) -> None:
        t = key[0]
        if t in self.skip:
            return
        n = len(cols["source_index"])
        if self.written[key] + self.buffered_rows[key] + n > self.counts[key]:
            raise RuntimeError(f"tile {t}: more {'ghost' if key[1] else 'own'} rows than planned")
        cols = {k: np.array(v) for k, v in cols.items()}  # a copy: a slice would keep the caller's block alive
        self.buffers.setdefault(key, []).append(cols)
        self.buffered_rows[key] += n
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
            write_rows(self.arrays[key], off, {k: v[:m] for k, v in cols.items()})
        self.written[key] += m
        self.buffered_rows[key] = total - m
        self.buffered_bytes -= sum(a.nbytes for p in parts for a in p.values())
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
        return sorted({t for (t, kind), n in self.counts.items()
                       if t not in self.skip and self.written[(t, kind)] != n})
