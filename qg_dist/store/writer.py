"""Out-of-core import: SCENE -> STORE.zarr (the tile store of :mod:`qg_dist.store.schema`).

Memory is bounded by the sizes of a part, a sample and a block, never by the scene:

1. *plan* (``partition.survey``): one validated pass: count, bounding box, columns and a bounded sample
   of the centres. A scene of at most ``2 * part_rows`` rows is one part. A larger one gets a kd-tree
   top chosen on the sample whose leaves (parts) hold about ``part_rows`` rows each, then a second pass
   appends every row to its part's spill runs (plus ghost candidates to the parts its reach touches);
   a part that overflows ``2 * part_rows`` is cut again from its runs (:mod:`qg_dist.store.partition`).
2. *build* (``part_tiles.build_part``, one task per part): the exact kd subtree of the part's own rows and
   its ghost counts. The subtrees are grafted under the sampled top (``kdtree.graft``): tiles are
   numbered depth first, and the kd arrays are written to ``index/``.
3. *tiles* (``part_tiles.write_part``, one task per part): one pass over the part's rows writes its tiles
   (own rows, ``shared`` flags, ghost copies) and their index entries.
4. *index* (``part_tiles.write_index``, one task per range of chunks): ``index/owner`` and ``index/row``.

Then the per-tile index, the root ``complete: true``, consolidated metadata and the rename
``STORE.zarr.partial -> STORE.zarr``. Tasks run in this process (``LocalTasks``) or on Ray
(``RayTasks``: ``qg tile --executor ray``). An interrupted import leaves only the ``.partial`` store;
re-running it with the same scene, labels and K resumes it: a finished plan is kept, parts whose subtree
or tiles are saved in the spill are not redone, complete tiles are not rewritten. Anything else in the
way (another scene, another K, a different schema version) is removed and the import restarts.

Notes: peak memory is one part's build (36 bytes per owned row, at most ``2 * part_rows`` = 4.2 M rows
by default: ~150 MB), the sample (38 bytes a row, ``sample_rows``), one block of rows (x ~3 while it is
regrouped) and the run / tile buffers (``buffer_bytes``); the same for 10^6 as for 10^9 Gaussians, except
the O(T) index. Disk: the spill holds the rows once more (plus their ghost candidates) until the end.
Time: two reads of the scene, one write and two reads of the spill, O(N log(N/K)) for the trees.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qg_dist.errors import QGInputError
from qg_dist.scene.label_bounds import LabelBounds
from qg_dist.scene.model import GaussianScene
from qg_dist.store import schema
from qg_dist.store.executors import ImportExecutor, LocalTasks
from qg_dist.store.kdtree import KdTree
from qg_dist.store.location import Location, parse_location
from qg_dist.store.part_tiles import BuildJob, IndexJob, WriteJob, build_part, write_index, write_part
from qg_dist.store.partition import (DEFAULT_PART_ROWS, DEFAULT_SAMPLE_ROWS, PartPlan, PartRows, SceneRows,
                                     SpillRows, Survey, sample_part, survey)
from qg_dist.store.blocks import LabelSource, SceneBlocks
from qg_dist.store.spill import SpillStore, body_dtype
from qg_dist.store.tile import GHOST_SIGMAS, TileIndex
from qg_dist.store.tile_writer import chunk_rows

DEFAULT_BLOCK = 1 << 19  # rows read at once (~40 MB of a degree-0 scene, ~140 MB at degree 3)
DEFAULT_BUFFER_BYTES = 128 << 20  # half for the spill runs being filled, half for the tile chunks
INDEX_TASK_CHUNKS = 8  # chunks of index/owner (2^18 rows each) per index task
BASE_TASK_BYTES = 400 << 20  # what a worker holds before its task's data (Python, numpy, numba, zarr)

ProgressFn = Callable[[str, int], None]  # (stage "plan" | "partition" | "tiles" | "index", rows just processed)


@dataclass
class ImportResult:
    url: str
    n_gaussians: int
    n_tiles: int
    max_per_tile: int
    status: str  # "written" | "resumed" | "up to date"
    resumed_tiles: int  # tiles found complete from an interrupted run and not rewritten
    seconds: float
    n_parts: int = 1  # kd subtrees imported as separate tasks
    stage_seconds: dict | None = None  # wall time of each stage: plan, build, tiles, index, finish


@dataclass
class _Import:
    """Everything the stages of one import share."""

    src: SceneBlocks
    labels: LabelSource | None
    want: dict
    k: int
    partial: Location
    spill: SpillStore
    executor: ImportExecutor
    block_size: int
    buffer_bytes: int
    part_rows: int
    sample_rows: int
    progress: ProgressFn | None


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


def _task_url(loc: Location) -> str:
    """How a task (maybe in another process, another cwd) reaches ``loc``."""
    return loc.path if loc.fs is None else loc.url


def _set_stage(root, attrs: dict, **changes) -> dict:
    attrs = {**attrs, **changes}
    root.update_attributes({schema.ROOT_ATTR: attrs})
    return attrs


# ---------------------------------------------------------------------------------------------------------
# where the import writes, and what it may resume
# ---------------------------------------------------------------------------------------------------------


def _wanted(src: SceneBlocks, labels: LabelSource | None, k: int) -> dict:
    return {"source": src.fingerprint, "labels_source": None if labels is None else labels.fingerprint,
            "max_per_tile": int(k)}


def _same_plan(attrs: dict | None, want: dict) -> bool:
    return (attrs is not None and attrs.get("format") == schema.FORMAT and attrs.get("version") == schema.VERSION
            and all(attrs.get(k) == v for k, v in want.items()))


def _up_to_date(final: Location, want: dict, overwrite: bool) -> dict | None:
    """The attributes of a complete store at ``final`` for the same inputs (nothing to do), None when the
    import must run; QGInputError when something else is in the way. Removes a complete store that is
    overwritten in place."""
    in_place = not final.can_rename
    partial = final if in_place else final.with_suffix(schema.PARTIAL_SUFFIX)
    if not final.exists():
        if final.any_exists() and (not in_place or not partial.exists()):
            raise QGInputError(final.url, "already exists and is not a tile store (remove it first)")
        return None
    attrs = read_root_attrs(final)
    complete = bool(attrs and attrs.get("complete"))
    if complete and not overwrite:
        if _same_plan(attrs, want):
            return attrs
        raise QGInputError(final.url, "already exists (pass --overwrite to replace it)")
    if not in_place and not overwrite:
        raise QGInputError(final.url, "already exists (pass --overwrite to replace it)")
    if in_place and complete:  # overwrite of a complete in-place store: start over
        final.remove()
    return None


def _resumable(imp: _Import) -> tuple[dict, PartPlan] | None:
    """The plan and parts of an interrupted import of the same inputs whose plan was finished."""
    if not imp.partial.exists():
        return None
    attrs = read_root_attrs(imp.partial)
    if not (_same_plan(attrs, imp.want) and attrs.get("stage") in ("parts", "tiles")):
        return None
    if not imp.spill.exists("parts.json"):
        return None
    return attrs, PartPlan.from_json(imp.spill.read("parts.json").decode(), imp.spill)


# ---------------------------------------------------------------------------------------------------------
# stage 1: the plan
# ---------------------------------------------------------------------------------------------------------


def _body(attrs: dict):
    return body_dtype(attrs["sh_coeffs"], labels=attrs["has_labels"], normals=attrs["has_normals"],
                      extra=list(attrs["extra"]))


def _rows_of(imp: _Import, part: int, body) -> PartRows:
    if part == 0:
        return SceneRows(imp.src, imp.labels, body)
    return SpillRows(imp.spill, part, body, block_rows=max(1, imp.block_size // 2))


def _sample_of(imp: _Import, part: int, rows: PartRows, sv: Survey) -> np.ndarray:
    """A sample of the owned rows of ``part`` with at least 2 rows (so its sample tree cuts the part):
    the survey's for the whole scene, else drawn from the part's keys; the budget doubles until it does
    (only a budget of a handful of rows can fall below 2)."""
    budget = imp.sample_rows
    sample = sv.sample if part == 0 else sample_part(rows, budget)
    while len(sample) < 2:
        budget *= 2
        sample = sample_part(rows, budget)
    return sample


def _plan(imp: _Import) -> tuple[dict, PartPlan, Survey]:
    """Survey the scene, cut it into parts, write the root description (stage "parts")."""
    imp.partial.remove()
    sv = survey(imp.src, sample_rows=imp.sample_rows, progress=imp.progress)
    if imp.labels is not None:
        imp.labels.check(sv.n)
    attrs = {
        "format": schema.FORMAT, "version": schema.VERSION, "complete": False, "stage": "plan",
        "n_gaussians": int(sv.n), **imp.want, **sv.columns, "has_labels": imp.labels is not None,
        "ghost_labels": imp.labels is not None,
        "ghost_sigmas": GHOST_SIGMAS,
        "bounds": "tile_bounds_*: union of the exact axis-aligned boxes of the 3-sigma ellipsoids",
    }
    root = _open_group(imp.partial, "w")
    root.update_attributes({schema.ROOT_ATTR: attrs})
    plan = PartPlan.whole(sv, imp.spill)
    body = _body(attrs)
    run_bytes, budget = min(32 << 20, imp.buffer_bytes // 4), imp.buffer_bytes // 2
    todo = plan.oversized(imp.part_rows)
    while todo:
        part = todo.pop()
        rows = _rows_of(imp, part, body)
        children = plan.split(part, _sample_of(imp, part, rows, sv), rows, imp.part_rows, run_bytes=run_bytes,
                              budget_bytes=budget, progress=imp.progress)
        todo += [c for c in children if plan.parts[c].own > 2 * imp.part_rows]
    imp.spill.write("parts.json", plan.to_json().encode())
    attrs = _set_stage(root, attrs, stage="parts", n_parts=len(plan.leaves()))
    return attrs, plan, sv


# ---------------------------------------------------------------------------------------------------------
# stage 2: subtrees -> the tree
# ---------------------------------------------------------------------------------------------------------


def _build_memory(own: int, rows: int) -> int:
    return BASE_TASK_BYTES + 60 * own + 24 * max(0, rows - own)


def _build(imp: _Import, attrs: dict, plan: PartPlan, sv: Survey | None) -> dict[int, dict]:
    """Every leaf part's subtree and ghost counts (a whole-scene part whose sample is complete is built
    from the sample: no pass over the scene)."""
    leaves = plan.leaves()
    keys = sv.sample if sv is not None and sv.complete and leaves == [0] else None
    body = _body(attrs)
    jobs = [BuildJob(p, _rows_of(imp, p, body), plan.parts[p].cell, plan.parts[p].own, imp.k, imp.spill, keys=keys)
            for p in leaves]
    biggest = max((plan.parts[p] for p in leaves), key=lambda q: q.own)
    out = imp.executor.map(build_part, jobs, memory=_build_memory(biggest.own, biggest.rows))
    return dict(zip(leaves, out))


def _write_tree(root, attrs: dict, plan: PartPlan, built: dict[int, dict], buffer_bytes: int):
    """Graft the subtrees, write the kd arrays and ghost counts; (tree, attrs, tile offset of each part)."""
    subtrees = {p: KdTree.from_arrays(a) for p, a in built.items()}
    tree = plan.tree(subtrees)
    offsets, off = {}, 0
    for p in plan.leaves():
        offsets[p] = off
        off += subtrees[p].n_tiles
    ig = root.require_group("index")
    for name, arr in tree.to_arrays().items():
        _write_small(ig, name, arr)
    ghosts = np.concatenate([built[p]["ghost_count"] for p in plan.leaves()])
    _write_small(ig, "tile_ghost_count", ghosts)
    rb = schema.row_bytes(attrs["sh_coeffs"], labels=attrs["has_labels"], normals=attrs["has_normals"],
                          n_extra=len(attrs["extra"]))
    most_tiles = max(t.n_tiles for t in subtrees.values())
    attrs = _set_stage(root, attrs, stage="tiles", n_tiles=tree.n_tiles, kd_depth=tree.depth,
                       chunk_rows=chunk_rows(int(tree.tile_counts.max()), most_tiles, rb, buffer_bytes))
    return tree, attrs, offsets


# ---------------------------------------------------------------------------------------------------------
# stage 3: tiles; stage 4: owner / row
# ---------------------------------------------------------------------------------------------------------


def _complete_tiles(root, n_tiles: int) -> set[int]:
    done = set()
    if "tiles" not in root:
        return done
    tiles = root["tiles"]
    for t in range(n_tiles):
        if str(t) in tiles and tiles[str(t)].attrs.get("complete") is True:
            done.add(t)
    return done


def _write_tiles(imp: _Import, root, attrs: dict, plan: PartPlan, built: dict[int, dict],
                 offsets: dict[int, int]) -> tuple[dict[int, dict], int]:
    """Every part's tiles; (result of each part, tiles kept from an interrupted run)."""
    n_tiles = int(attrs["n_tiles"])
    root.require_group("tiles")  # here, once: parallel tasks creating it would race
    skip = _complete_tiles(root, n_tiles)
    body = _body(attrs)
    url = _task_url(imp.partial)
    jobs = []
    for p in plan.leaves():
        sub = built[p]
        mine = {t for t in skip if offsets[p] <= t < offsets[p] + len(sub["ghost_count"])}
        jobs.append(WriteJob(p, _rows_of(imp, p, body), {k: v for k, v in sub.items() if k != "ghost_count"},
                             sub["ghost_count"], offsets[p], url, imp.partial.storage_options or None, attrs,
                             int(attrs["chunk_rows"]), imp.buffer_bytes // 2, imp.spill, int(attrs["n_gaussians"]),
                             mine))
    memory = BASE_TASK_BYTES + imp.buffer_bytes + 4 * imp.block_size * body.itemsize

    def done(job, _res):
        if imp.progress:
            imp.progress("tiles", int(plan.parts[job.part].own))

    out = imp.executor.map(write_part, jobs, memory=memory, progress=done)
    return dict(zip(plan.leaves(), out)), len(skip)


def _write_owner_rows(imp: _Import, root, n: int, plan: PartPlan, results: dict[int, dict]) -> None:
    ig = root.require_group("index")
    rows = min(n, schema.INDEX_CHUNK_ROWS)
    for name in ("owner", "row"):
        ig.create_array(name, shape=(n,), dtype="int32", chunks=(rows,), compressors=schema.compressors(),
                        fill_value=-1, overwrite=True)
    leaves = plan.leaves()
    cum = {p: np.concatenate([[0], np.cumsum(results[p]["hist"])]) for p in leaves}
    n_chunks = -(-n // schema.INDEX_CHUNK_ROWS)
    url = _task_url(imp.partial)
    jobs = []
    for c0 in range(0, n_chunks, INDEX_TASK_CHUNKS):
        c1 = min(n_chunks, c0 + INDEX_TASK_CHUNKS)
        parts = [(p, int(cum[p][c0]), int(cum[p][c1] - cum[p][c0])) for p in leaves if cum[p][c1] > cum[p][c0]]
        jobs.append(IndexJob(c0 * schema.INDEX_CHUNK_ROWS, min(n, c1 * schema.INDEX_CHUNK_ROWS), parts, url,
                             imp.partial.storage_options or None, imp.spill))

    def done(job, _res):
        if imp.progress:
            imp.progress("index", job.hi - job.lo)

    imp.executor.map(write_index, jobs, memory=BASE_TASK_BYTES + 40 * INDEX_TASK_CHUNKS * schema.INDEX_CHUNK_ROWS,
                     progress=done)


def _tile_index(tree: KdTree, plan: PartPlan, results: dict[int, dict]) -> TileIndex:
    cat = {k: np.concatenate([results[p][k] for p in plan.leaves()])
           for k in ("centre_lo", "centre_hi", "bounds_lo", "bounds_hi", "max_scale", "ghost_count", "draw_lo",
                     "draw_hi", "draw_max_scale")}
    nodes = tree.tile_nodes
    return TileIndex(tree.count[nodes], nodes, tree.cell_lo[nodes], tree.cell_hi[nodes], **cat)


def _instances(plan: PartPlan, results: dict[int, dict]) -> LabelBounds | None:
    """The instances' bounds merged over the parts (None when a part resumed from an older import lacks
    them: readers then compute them from the tiles)."""
    parts = []
    for p in plan.leaves():
        r = results[p]
        if "instance_labels" not in r:
            return None
        parts.append(LabelBounds.from_arrays({k: r[f"instance_{k}"] for k in ("labels", "lo", "hi", "max_scale")}))
    return LabelBounds.merge(parts)


def _finish(imp: _Import, root, attrs: dict, index: TileIndex, final: Location,
            instances: LabelBounds | None = None) -> None:
    """Tile index (and the instances' bounds of a labelled scene), spill removed, ``complete``, consolidated
    metadata, rename into place."""
    ig = root.require_group("index")
    for name, arr in index.to_arrays().items():
        _write_small(ig, name, arr)
    if instances is not None:
        for name, arr in schema.instance_arrays(instances).items():
            _write_small(ig, name, arr)
    imp.spill.remove()
    _set_stage(root, attrs, complete=True, stage="complete")
    _consolidate(imp.partial)
    if imp.partial.url == final.url:  # in place (object stores)
        return
    if final.any_exists():
        old = final.with_suffix(f".old-{os.getpid()}")
        final.rename_to(old)
        imp.partial.rename_to(final)
        old.remove()
    else:
        imp.partial.rename_to(final)


# ---------------------------------------------------------------------------------------------------------
# the import
# ---------------------------------------------------------------------------------------------------------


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
    executor: ImportExecutor | None = None,
    part_rows: int = DEFAULT_PART_ROWS,
    sample_rows: int = DEFAULT_SAMPLE_ROWS,
) -> ImportResult:
    """Tile ``source`` (a scene file, or a scene in memory) into the store ``out`` (path or fsspec URL).

    Atomic and resumable (module docstring). ``out`` existing and complete for the same inputs: nothing
    to do ("up to date"); existing otherwise: QGInputError unless ``overwrite``. ``executor``: where the
    per-part tasks run (default ``LocalTasks()``; ``executors.RayTasks`` for a cluster, which must then
    reach ``source`` and ``out`` by the same names). ``part_rows``: target rows of a part (one task's
    memory); ``sample_rows``: rows of the sample the top of the tree is chosen on.
    """
    t0 = time.perf_counter()
    if int(max_per_tile) < 1:
        raise QGInputError(None, f"--max-per-tile must be >= 1, got {max_per_tile}")
    if int(part_rows) < 1 or int(sample_rows) < 2:
        raise QGInputError(None, f"part_rows must be >= 1 and sample_rows >= 2, got {part_rows}, {sample_rows}")
    k = int(max_per_tile)
    final = parse_location(out, storage_options)
    src = SceneBlocks(source, block_size)
    lab = None if labels is None else LabelSource(labels)
    want = _wanted(src, lab, k)
    done = _up_to_date(final, want, overwrite)
    if done is not None:
        return ImportResult(final.url, int(done["n_gaussians"]), int(done["n_tiles"]), k, "up to date", 0,
                            time.perf_counter() - t0, int(done.get("n_parts", 1)))
    partial = final if not final.can_rename else final.with_suffix(schema.PARTIAL_SUFFIX)
    imp = _Import(src, lab, want, k, partial, SpillStore(_task_url(partial), partial.storage_options or None),
                  executor or LocalTasks(), int(block_size), int(buffer_bytes), max(int(part_rows), k),
                  int(sample_rows), progress)

    clock = _StageClock()
    resumed = _resumable(imp)
    if resumed is None:
        attrs, plan, sv = _plan(imp)
    else:
        (attrs, plan), sv = resumed, None
        if lab is not None:
            lab.check(int(attrs["n_gaussians"]))
    clock.lap("plan")
    root = _open_group(partial, "r+")
    built = _build(imp, attrs, plan, sv)
    tree, attrs, offsets = _write_tree(root, attrs, plan, built, imp.buffer_bytes)
    clock.lap("build")
    results, kept = _write_tiles(imp, root, attrs, plan, built, offsets)
    clock.lap("tiles")
    n = int(attrs["n_gaussians"])
    _write_owner_rows(imp, root, n, plan, results)
    clock.lap("index")
    _finish(imp, root, attrs, _tile_index(tree, plan, results), final,
            _instances(plan, results) if attrs["has_labels"] else None)
    clock.lap("finish")
    return ImportResult(final.url, n, tree.n_tiles, k, "resumed" if kept else "written", kept,
                        time.perf_counter() - t0, len(plan.leaves()), clock.seconds)


class _StageClock:
    def __init__(self):
        self.t = time.perf_counter()
        self.seconds: dict[str, float] = {}

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.seconds[stage] = round(now - self.t, 3)
        self.t = now
