"""Spill runs: the rows of one part of a scene, kept on the store's filesystem while it is imported.

An out-of-core import (:mod:`qg_dist.store.writer`) cuts the scene into *parts* (subtrees of the kd-tree,
:mod:`qg_dist.store.partition`) and appends each part's rows to immutable *run* files, in source order::

    STORE.zarr.partial/_import/parts.json                  the parts (cells, row counts, which were cut again)
    STORE.zarr.partial/_import/parts/<part>/split.npz      the sample tree a part was cut along
    STORE.zarr.partial/_import/parts/<part>/runs/<seq>     n key records, then n body records
    STORE.zarr.partial/_import/parts/<part>/index/<seq>    (source_index, tile, row) of its own rows
    STORE.zarr.partial/_import/parts/<part>/tree.npz       its subtree (once built)
    STORE.zarr.partial/_import/parts/<part>/result.npz     its per-tile index entries (once its tiles are written)

A *key* record (``KEY_DTYPE``, 38 bytes) holds what the kd build and the ghost routing read: the centre,
the 3-sigma half extents, the largest log scale, the source index, ``own`` (1: the part owns the row;
0: a copy of a neighbour part's row that can reach this part's cell, a ghost candidate) and
``shared_out`` (1: the row reaches another part's cell). A *body* record holds the rest of the row
(``body_dtype``). Runs live beside the tiles so that every worker of a cluster reads them where it reads
the store (local folder, ``file://``, object store); ``remove`` drops them before the store is completed.

Rows are handled in memory as :class:`Rows` (a key and a body record array of equal length).
"""

from __future__ import annotations

import io
import os
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

KEY_DTYPE = np.dtype([("positions", "<f4", (3,)), ("extent", "<f4", (3,)), ("max_log_scale", "<f4"),
                      ("source_index", "<i8"), ("own", "u1"), ("shared_out", "u1")])
INDEX_DTYPE = np.dtype([("source_index", "<i8"), ("tile", "<i4"), ("row", "<i4")])
SPILL_DIR = "_import"


def body_dtype(sh_coeffs: int, *, labels: bool, normals: bool, extra: list[str]) -> np.dtype:
    """The record of a row's other columns, named as the tile arrays (``extra/<name>`` for extras)."""
    fields = [("scales", "<f4", (3,)), ("quats", "<f4", (4,)), ("opacity", "<f4"), ("sh", "<f4", (int(sh_coeffs), 3))]
    if labels:
        fields.append(("labels", "<i4"))
    if normals:
        fields.append(("normals", "<f4", (3,)))
    fields += [(f"extra/{name}", "<f4") for name in extra]
    return np.dtype(fields)


@dataclass
class Rows:
    """Rows of a scene in record form: ``key`` [n] KEY_DTYPE, ``body`` [n] body_dtype (None: keys only)."""

    key: np.ndarray
    body: np.ndarray | None

    def __len__(self) -> int:
        return int(self.key.shape[0])

    def take(self, idx) -> "Rows":
        """Rows ``idx`` (a slice: views; an index array: copies)."""
        if isinstance(idx, slice):
            return Rows(self.key[idx], None if self.body is None else self.body[idx])
        return Rows(take_records(self.key, idx), None if self.body is None else take_records(self.body, idx))

    @staticmethod
    def concat(parts: list["Rows"]) -> "Rows":
        if len(parts) == 1:
            return parts[0]
        body = None if parts[0].body is None else np.concatenate([p.body for p in parts])
        return Rows(np.concatenate([p.key for p in parts]), body)

    @property
    def nbytes(self) -> int:
        return int(self.key.nbytes + (0 if self.body is None else self.body.nbytes))


def take_records(rec: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``rec[idx]`` for a record array, copied as opaque bytes (numpy's per-field copy of structured
    records is 5-25x slower)."""
    raw = np.dtype((np.void, rec.dtype.itemsize))
    return np.take(np.ascontiguousarray(rec).view(raw), np.asarray(idx)).view(rec.dtype)


def rows_of_block(block, first: int, labels: np.ndarray | None, body: np.dtype, *, extent: bool = True) -> Rows:
    """The rows of a scene block (a GaussianScene whose row 0 is source row ``first``), all owned.
    ``extent``: compute the 3-sigma half extents (what the kd build reads); else zeros."""
    from qg_dist.store.extents import half_extents

    n = len(block)
    key = np.zeros(n, KEY_DTYPE)
    key["positions"] = block.positions
    if extent and n:
        key["extent"] = half_extents(block.scales, block.quats)
    key["max_log_scale"] = block.scales.max(axis=1) if n else 0
    key["source_index"] = np.arange(first, first + n, dtype=np.int64)
    key["own"] = 1
    rec = np.empty(n, body)
    rec["scales"], rec["quats"], rec["opacity"], rec["sh"] = block.scales, block.quats, block.opacity, block.sh
    names = body.names
    if "labels" in names:
        rec["labels"] = labels
    if "normals" in names:
        if block.normals is None:
            from qg_dist.errors import QGInputError

            raise QGInputError(None, "some blocks of the scene have normals and others not")
        rec["normals"] = block.normals
    for name in names:
        if name.startswith("extra/"):
            rec[name] = block.extra[name[6:]]
    return Rows(key, rec)


class SpillStore:
    """The ``_import`` folder of a store being imported: run files and small result files, on a local
    folder or an fsspec filesystem. Pickles as (url, storage options), so Ray tasks can open it."""

    def __init__(self, url: str, storage_options: dict | None = None):
        self.url = str(url)
        self.storage_options = dict(storage_options or {})
        self._loc = None

    def __getstate__(self):
        return {"url": self.url, "storage_options": self.storage_options, "_loc": None}

    @property
    def loc(self):
        if self._loc is None:
            from qg_dist.store.location import parse_location

            self._loc = parse_location(self.url, self.storage_options or None)
        return self._loc

    def _path(self, rel: str) -> str:
        base = self.loc.path
        return os.path.join(base, SPILL_DIR, rel) if self.loc.fs is None else f"{base}/{SPILL_DIR}/{rel}"

    def write(self, rel: str, data: bytes | memoryview | list) -> None:
        """Write a file whole (``data``: bytes or a list of buffers written back to back); locally through a
        temporary name and a rename, so a file that exists is complete."""
        chunks = data if isinstance(data, list) else [data]
        path = self._path(rel)
        if self.loc.fs is None:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            tmp = f"{path}.tmp-{os.getpid()}"
            with open(tmp, "wb") as f:
                for c in chunks:
                    f.write(c)
            os.replace(tmp, path)
        else:
            self.loc.fs.makedirs(path.rsplit("/", 1)[0], exist_ok=True)  # a no-op on object stores
            self.loc.fs.pipe_file(path, b"".join(bytes(c) for c in chunks))

    def read(self, rel: str, start: int = 0, end: int | None = None) -> bytes:
        path = self._path(rel)
        if self.loc.fs is None:
            with open(path, "rb") as f:
                f.seek(start)
                return f.read(-1 if end is None else end - start)
        return self.loc.fs.cat_file(path, start=start, end=end)

    def exists(self, rel: str) -> bool:
        path = self._path(rel)
        return os.path.exists(path) if self.loc.fs is None else bool(self.loc.fs.exists(path))

    def listdir(self, rel: str) -> list[tuple[str, int]]:
        """(name, size) of the files in a folder, sorted by name ([] when it does not exist)."""
        path = self._path(rel)
        if self.loc.fs is None:
            if not os.path.isdir(path):
                return []
            out = [(e.name, e.stat().st_size) for e in os.scandir(path) if e.is_file() and ".tmp-" not in e.name]
        else:
            if not self.loc.fs.exists(path):
                return []
            out = [(str(e["name"]).rstrip("/").rsplit("/", 1)[-1], int(e["size"]))
                   for e in self.loc.fs.ls(path, detail=True) if e["type"] == "file"]
        return sorted(out)

    def remove(self, rel: str = "") -> None:
        path = self._path(rel).rstrip("/")
        if self.loc.fs is None:
            import shutil

            if os.path.isdir(path):
                shutil.rmtree(path)
            elif os.path.exists(path):
                os.unlink(path)
        elif self.loc.fs.exists(path):
            self.loc.fs.rm(path, recursive=True)

    def save_arrays(self, rel: str, arrays: dict[str, np.ndarray]) -> None:
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        self.write(rel, buf.getvalue())

    def load_arrays(self, rel: str) -> dict[str, np.ndarray] | None:
        """The arrays saved at ``rel``, or None when there is no (readable) file."""
        if not self.exists(rel):
            return None
        try:
            with np.load(io.BytesIO(self.read(rel))) as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError):
            return None


def run_name(seq: int) -> str:
    return f"{seq:08d}"


def part_dir(part: int) -> str:
    return f"parts/{int(part)}"


class RunWriter:
    """Append rows to the runs of many parts with bounded memory.

    A part's rows are copied into its own two growing byte buffers (keys, bodies) until they reach
    ``run_bytes``; when all buffers together pass ``budget_bytes`` the largest are written out early
    (smaller runs, never more memory). Copying (rather than keeping the caller's slices) is what makes
    the budget true: a kept slice would hold the caller's whole block alive. Rows must be added in
    source order per part; a part's runs, read in name order, give its rows back in that order.
    """

    def __init__(self, spill: SpillStore, *, run_bytes: int = 32 << 20, budget_bytes: int = 128 << 20):
        self.spill = spill
        self.run_bytes = int(run_bytes)
        self.budget = int(budget_bytes)
        self.keys: dict[int, bytearray] = {}
        self.bodies: dict[int, bytearray] = {}
        self.total = 0
        self.seq: dict[int, int] = {}
        self.rows: dict[int, int] = {}  # rows written or buffered per part
        self.own: dict[int, int] = {}

    def buffered(self, part: int) -> int:
        return len(self.keys.get(part, b"")) + len(self.bodies.get(part, b""))

    def add(self, part: int, rows: Rows) -> None:
        if not len(rows):
            return
        part = int(part)
        self.keys.setdefault(part, bytearray()).extend(memoryview(np.ascontiguousarray(rows.key)).cast("B"))
        self.bodies.setdefault(part, bytearray()).extend(memoryview(np.ascontiguousarray(rows.body)).cast("B"))
        self.total += rows.nbytes
        self.rows[part] = self.rows.get(part, 0) + len(rows)
        self.own[part] = self.own.get(part, 0) + int(np.count_nonzero(rows.key["own"]))
        if self.buffered(part) >= self.run_bytes:
            self.flush(part)
        while self.total > self.budget:
            self.flush(max(self.keys, key=self.buffered))

    def flush(self, part: int) -> None:
        keys, bodies = self.keys.pop(part, None), self.bodies.pop(part, None)
        if not keys:
            return
        self.total -= len(keys) + len(bodies)
        seq = self.seq.get(part, 0)
        self.seq[part] = seq + 1
        self.spill.write(f"{part_dir(part)}/runs/{run_name(seq)}", [keys, bodies])

    def close(self) -> None:
        for part in list(self.keys):
            self.flush(part)


def iter_runs(spill: SpillStore, part: int, body: np.dtype, *, keys_only: bool = False,
              block_rows: int = 1 << 20) -> Iterator[Rows]:
    """The rows of ``part`` in source order, in blocks of about ``block_rows`` (whole runs joined);
    ``keys_only``: only the key bytes of each run are read (``Rows.body`` is None)."""
    kb, bb = KEY_DTYPE.itemsize, body.itemsize
    pending: list[Rows] = []
    have = 0
    for name, size in spill.listdir(f"{part_dir(part)}/runs"):
        rel = f"{part_dir(part)}/runs/{name}"
        n = size // (kb + bb)
        if n * (kb + bb) != size:
            raise RuntimeError(f"spill run {rel} has {size} bytes, not a whole number of {kb + bb}-byte rows")
        if keys_only:
            rows = Rows(np.frombuffer(spill.read(rel, 0, n * kb), KEY_DTYPE), None)
        else:
            raw = spill.read(rel)
            rows = Rows(np.frombuffer(raw, KEY_DTYPE, count=n), np.frombuffer(raw, body, count=n, offset=n * kb))
        pending.append(rows)
        have += n
        if have >= block_rows:
            yield Rows.concat(pending)
            pending, have = [], 0
    if pending:
        yield Rows.concat(pending)


def iter_index(spill: SpillStore, part: int, start: int, count: int) -> np.ndarray:
    """Rows ``start : start + count`` of a part's (source_index, tile, row) records."""
    out = []
    pos = 0
    ib = INDEX_DTYPE.itemsize
    for name, size in spill.listdir(f"{part_dir(part)}/index"):
        n = size // ib
        lo, hi = max(start, pos), min(start + count, pos + n)
        if lo < hi:
            raw = spill.read(f"{part_dir(part)}/index/{name}", (lo - pos) * ib, (hi - pos) * ib)
            out.append(np.frombuffer(raw, INDEX_DTYPE))
        pos += n
        if pos >= start + count:
            break
    got = np.concatenate(out) if out else np.zeros(0, INDEX_DTYPE)
    if len(got) != count:
        raise RuntimeError(f"index records of part {part}: {len(got)} rows at {start}, expected {count}")
    return got
