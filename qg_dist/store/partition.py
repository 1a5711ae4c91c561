"""Out-of-core kd planning: cut a scene into *parts* (kd subtrees) that each fit in a bounded memory.

The top of the kd-tree is chosen on a bounded sample, the rest exactly per part:

1. ``survey``: one pass over the scene: the count, the bounding box of the centres (the root cell), the
   columns, and a deterministic pseudo-random sample of at most ``sample_rows`` rows (a row is kept when a
   hash of its source index is below a threshold; the threshold halves whenever the sample overflows, so
   the sample is uniform over the rows and never larger than its budget, whatever N is).
2. ``sample_tree``: the kd rule of ``build_kdtree`` (median splits, extent-aware axes, index splits for
   coincident centres) run on the sample, stopping at leaves that stand for about ``part_rows`` rows
   (``part_rows * sample / N`` sample rows). Its leaves are the parts.
3. ``partition``: a second pass routes every row to its part (``KdTree.route``) and appends it to that
   part's spill runs (:mod:`qg_dist.store.spill`); a row whose ghost reach (``tile.ghost_pairs``) touches
   other parts' cells is also appended to theirs as a ghost candidate (``own = 0``) and flagged
   ``shared_out`` in its own part.

Each part is then built exactly in memory (``build_kdtree`` on its own rows with its cell as the root
cell, :mod:`qg_dist.store.part_tiles`) and the subtrees are grafted under the sampled top
(``kdtree.graft``). A part that came out larger than ``2 * part_rows`` (a sample that misjudged a
region) is cut again the same way from its own runs (``PartPlan.split``), so no part ever exceeds the
bound. A scene of at most ``2 * part_rows`` rows is one part: no sample tree, no spill, and exactly the
tree ``build_kdtree`` gives on all centres.

Notes: memory is the sample (38 bytes a row), one block and the run buffers (``RunWriter``); time is two
reads of the scene plus one write of the spill (every row, plus a copy per other part its reach touches).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Protocol

import numpy as np

from qg_dist.errors import QGInputError
from qg_dist.store.kdtree import KdTree, build_kdtree, graft
from qg_dist.store.spill import KEY_DTYPE, Rows, RunWriter, SpillStore, iter_runs, part_dir, rows_of_block
from qg_dist.store.blocks import LabelSource, SceneBlocks
from qg_dist.store.tile import ghost_pairs

DEFAULT_PART_ROWS = 1 << 21  # target rows of a part; a part never holds more than twice this many
DEFAULT_SAMPLE_ROWS = 1 << 20
SLICE_ROWS = 1 << 18  # rows partitioned at once (bounds the temporaries of one block)
MAX_SPLIT_DEPTH = 24

ProgressFn = Callable[[str, int], None]


def _keep_threshold(src: np.ndarray) -> np.ndarray:
    """[n] uint64 in [0, 2^32): a fixed pseudo-random hash of each source index (Fibonacci hashing)."""
    return (src.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(32)


class Sampler:
    """A uniform sample of at most ``budget`` key records, chosen by ``_keep_threshold(source index) < limit``."""

    def __init__(self, budget: int):
        self.budget = max(2, int(budget))
        self.limit = 1 << 32  # keep everything until the budget overflows
        self.parts: list[np.ndarray] = []
        self.size = 0

    @property
    def complete(self) -> bool:
        return self.limit == 1 << 32

    def select(self, src: np.ndarray) -> np.ndarray:
        """Which of these rows (source indices ``src``) to offer to ``add``."""
        if self.complete:
            return np.ones(len(src), bool)
        return _keep_threshold(src) < np.uint64(self.limit)

    def add(self, keys: np.ndarray) -> None:
        if not len(keys):
            return
        self.parts.append(keys)
        self.size += len(keys)
        while self.size > self.budget:
            self.limit //= 2
            kept = np.concatenate(self.parts)
            kept = kept[_keep_threshold(kept["source_index"]) < np.uint64(self.limit)]
            self.parts, self.size = [kept], len(kept)

    def keys(self) -> np.ndarray:
        return np.concatenate(self.parts) if self.parts else np.zeros(0, KEY_DTYPE)


@dataclass
class Survey:
    n: int
    lo: np.ndarray  # [3] float64 bounding box of the centres (the root cell)
    hi: np.ndarray
    columns: dict  # sh_coeffs, sh_degree, has_normals, extra
    sample: np.ndarray  # KEY_DTYPE records, in source order
    complete: bool  # the sample holds every row


def survey(src: SceneBlocks, *, sample_rows: int = DEFAULT_SAMPLE_ROWS, progress: ProgressFn | None = None) -> Survey:
    """One validated pass over the scene (see the module docstring)."""
    from qg_dist.store.extents import half_extents

    sampler = Sampler(sample_rows)
    lo = np.full(3, np.inf, np.float32)
    hi = np.full(3, -np.inf, np.float32)
    n, first = 0, None
    for start, block in src.blocks(validate=True):
        b = len(block)
        if start != n:
            raise QGInputError(src.path, f"blocks out of order ({start} after {n} rows)")
        if first is None:
            first = block
        if b:
            np.minimum(lo, block.positions.min(axis=0), out=lo)
            np.maximum(hi, block.positions.max(axis=0), out=hi)
            idx = np.arange(start, start + b, dtype=np.int64)
            sel = np.flatnonzero(sampler.select(idx))
            keys = np.zeros(len(sel), KEY_DTYPE)
            keys["positions"] = block.positions[sel]
            keys["extent"] = half_extents(block.scales[sel], block.quats[sel])
            keys["max_log_scale"] = block.scales[sel].max(axis=1) if len(sel) else 0
            keys["source_index"] = idx[sel]
            keys["own"] = 1
            sampler.add(keys)
        n = start + b
        if progress:
            progress("plan", b)
    if first is None or n == 0:
        raise QGInputError(src.path, "scene has no Gaussians: nothing to tile")
    if src.n is not None and n != src.n:
        raise QGInputError(src.path, f"holds {n} vertices, its header says {src.n}")
    columns = {"sh_coeffs": int(first.sh.shape[1]), "sh_degree": int(first.sh_degree),
               "has_normals": first.normals is not None, "extra": sorted(first.extra)}
    return Survey(n, lo.astype(np.float64), hi.astype(np.float64), columns, sampler.keys(), sampler.complete)


def sample_tree(sample: np.ndarray, n_rows: int, part_rows: int, cell: tuple[np.ndarray, np.ndarray]) -> KdTree:
    """The kd-tree of the sample records (KEY_DTYPE) of a region of ``n_rows`` rows, cut until each leaf
    stands for at most about ``part_rows`` rows; root cell ``cell``."""
    m = len(sample)
    leaf = max(1, int(part_rows * m // max(n_rows, 1)))
    ext = np.ascontiguousarray(sample["extent"], np.float32)
    return build_kdtree(np.ascontiguousarray(sample["positions"], np.float32), leaf, extents=ext,
                        index=np.ascontiguousarray(sample["source_index"]), overwrite=True, cell=cell)


# ---------------------------------------------------------------------------------------------------------
# rows of a part: the scene itself (one part) or its spill runs
# ---------------------------------------------------------------------------------------------------------


class PartRows(Protocol):
    """The rows of one part, in source order, a block at a time: ``SceneRows`` (the whole scene is one
    part: no spill) or ``SpillRows`` (a part's spill runs). Both pickle small, for Ray tasks."""

    def blocks(self, *, keys_only: bool = False, extent: bool = True) -> Iterator[Rows]:
        """Blocks of rows; ``keys_only``: no bodies; ``extent``: the keys need the 3-sigma extents
        (a spill has them already)."""
        ...


class SceneRows:
    """Every row of the scene as the rows of one part (all owned, nothing shared out)."""

    def __init__(self, src: SceneBlocks, labels: LabelSource | None, body: np.dtype):
        self.src, self.labels, self.body = src, labels, body

    def blocks(self, *, keys_only: bool = False, extent: bool = True) -> Iterator[Rows]:
        self.src.check_unchanged()
        for lo, block in self.src.blocks(validate=False):
            lab = None if self.labels is None else self.labels.block(lo, lo + len(block))
            rows = rows_of_block(block, lo, lab, self.body, extent=extent)
            yield Rows(rows.key, None) if keys_only else rows


class SpillRows:
    """The rows of part ``part`` from its spill runs (owned rows and ghost candidates, source order)."""

    def __init__(self, spill: SpillStore, part: int, body: np.dtype, block_rows: int = 1 << 20):
        self.spill, self.part, self.body, self.block_rows = spill, int(part), body, int(block_rows)

    def blocks(self, *, keys_only: bool = False, extent: bool = True) -> Iterator[Rows]:
        yield from iter_runs(self.spill, self.part, self.body, keys_only=keys_only, block_rows=self.block_rows)


# ---------------------------------------------------------------------------------------------------------
# the partition pass
# ---------------------------------------------------------------------------------------------------------


def partition(blocks: Iterator[Rows], tree: KdTree, writer: RunWriter, part_ids: np.ndarray, *,
              progress: ProgressFn | None = None, slice_rows: int = SLICE_ROWS) -> None:
    """Append every row of ``blocks`` to the runs of the part its centre routes to in ``tree`` (leaf ``t`` ->
    part ``part_ids[t]``), and a ghost candidate copy to every other part its ghost reach touches.
    Owned rows come from rows with ``own = 1``; rows that are already ghost candidates stay candidates."""
    for rows in blocks:
        for s in range(0, len(rows), slice_rows):
            _partition_slice(rows.take(slice(s, s + slice_rows)), tree, writer, part_ids)
        if progress:
            progress("partition", int(np.count_nonzero(rows.key["own"])))


def _partition_slice(rows: Rows, tree: KdTree, writer: RunWriter, part_ids: np.ndarray) -> None:
    key = rows.key
    n = len(key)
    own = key["own"] == 1
    src = key["source_index"]
    pos = key["positions"]
    oi = np.flatnonzero(own)
    owner = np.full(n, -1, np.int32)
    owner[oi] = tree.route(pos[oi], src[oi])
    g_rows, g_tiles = ghost_pairs(tree, pos, key["max_log_scale"][:, None], src, owner)
    shared = np.zeros(n, bool)
    shared[g_rows] = True
    sel = np.concatenate([oi, g_rows])
    dest = np.concatenate([owner[oi], g_tiles])
    flag = np.concatenate([np.ones(len(oi), np.uint8), np.zeros(len(g_rows), np.uint8)])
    order = np.lexsort((sel, dest))  # by part, then source order
    sel, dest, flag = sel[order], dest[order], flag[order]
    out = rows.take(sel)
    out.key["own"] = flag
    out.key["shared_out"] = np.where(flag == 1, (key["shared_out"][sel] == 1) | shared[sel], 0)
    cuts = np.flatnonzero(np.diff(dest)) + 1
    for s, e in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(dest)]])):
        writer.add(int(part_ids[dest[s]]), out.take(slice(int(s), int(e))))


# ---------------------------------------------------------------------------------------------------------
# the plan of parts
# ---------------------------------------------------------------------------------------------------------


@dataclass
class Part:
    id: int
    lo: list[float]  # its cell
    hi: list[float]
    own: int  # rows it owns
    rows: int  # rows in its runs (owned + ghost candidates); 0 for the whole-scene part 0
    depth: int = 0
    children: list[int] = field(default_factory=list)  # when split: the parts under its sample tree's leaves

    @property
    def cell(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.lo, np.float64), np.asarray(self.hi, np.float64)


class PartPlan:
    """The parts of a scene: part 0 is the whole scene; a split part has a sample tree (saved in the spill
    as ``parts/<id>/split.npz``) whose leaf ``t`` is part ``children[t]``. Leaves are built and written."""

    def __init__(self, parts: list[Part], spill: SpillStore):
        self.parts = parts
        self.spill = spill

    @staticmethod
    def whole(sv: Survey, spill: SpillStore) -> "PartPlan":
        return PartPlan([Part(0, sv.lo.tolist(), sv.hi.tolist(), sv.n, 0)], spill)

    def to_json(self) -> str:
        return json.dumps([asdict(p) for p in self.parts])

    @staticmethod
    def from_json(text: str, spill: SpillStore) -> "PartPlan":
        return PartPlan([Part(**d) for d in json.loads(text)], spill)

    def leaves(self) -> list[int]:
        """Leaf parts in kd (depth-first, left-first) order: the order of their tiles."""
        out, stack = [], [0]
        while stack:
            p = self.parts[stack.pop()]
            if p.children:
                stack.extend(reversed(p.children))
            else:
                out.append(p.id)
        return out

    def split_tree(self, part: int) -> KdTree:
        a = self.spill.load_arrays(f"{part_dir(part)}/split.npz")
        if a is None:
            raise RuntimeError(f"the sample tree of part {part} is missing from the spill")
        return KdTree.from_arrays(a)

    def tree(self, subtrees: dict[int, KdTree]) -> KdTree:
        """The whole kd-tree, from each leaf part's built subtree."""
        def of(pid: int) -> KdTree:
            p = self.parts[pid]
            if not p.children:
                return subtrees[pid]
            return graft(self.split_tree(pid), [of(c) for c in p.children])

        return of(0)

    def split(self, part: int, sample: np.ndarray, rows: PartRows, part_rows: int, *,
              run_bytes: int, budget_bytes: int, progress: ProgressFn | None = None) -> list[int]:
        """Cut ``part`` along the sample tree of ``sample`` and partition its rows into new child parts;
        their ids (the part's runs are removed once its children hold them)."""
        p = self.parts[part]
        if p.depth >= MAX_SPLIT_DEPTH:
            raise RuntimeError(f"part {part} still holds {p.own} rows after {p.depth} cuts")
        tree = sample_tree(sample, p.own, part_rows, p.cell)
        first = len(self.parts)
        ids = np.arange(first, first + tree.n_tiles)
        writer = RunWriter(self.spill, run_bytes=run_bytes, budget_bytes=budget_bytes)
        partition(rows.blocks(extent=True), tree, writer, ids, progress=progress)
        writer.close()
        nodes = tree.tile_nodes
        for t, pid in enumerate(ids):
            lo, hi = tree.cell_lo[nodes[t]], tree.cell_hi[nodes[t]]
            self.parts.append(Part(int(pid), lo.tolist(), hi.tolist(), writer.own.get(int(pid), 0),
                                   writer.rows.get(int(pid), 0), p.depth + 1))
        missing = [int(pid) for pid in ids if self.parts[pid].own == 0]
        if missing:  # every leaf holds a sample row, and sample rows are rows: cannot happen
            raise RuntimeError(f"parts {missing[:5]} of part {part} own no rows")
        self.spill.save_arrays(f"{part_dir(part)}/split.npz", tree.to_arrays())
        p.children = [int(i) for i in ids]
        if part != 0:
            self.spill.remove(f"{part_dir(part)}/runs")
        return p.children

    def oversized(self, part_rows: int) -> list[int]:
        return [p.id for p in self.parts if not p.children and p.own > 2 * part_rows]


def sample_part(rows: PartRows, budget: int) -> np.ndarray:
    """A uniform sample (``Sampler``) of the owned rows of a part, from its keys."""
    sampler = Sampler(budget)
    for block in rows.blocks(keys_only=True, extent=True):
        k = block.key[block.key["own"] == 1]
        sampler.add(np.array(k[sampler.select(k["source_index"])]))
    return sampler.keys()


__all__ = ["DEFAULT_PART_ROWS", "DEFAULT_SAMPLE_ROWS", "Part", "PartPlan", "PartRows", "SceneRows", "SpillRows",
           "Survey", "partition", "sample_part", "sample_tree", "survey"]
