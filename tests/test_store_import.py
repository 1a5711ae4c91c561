"""Out-of-core import: sampled kd top, exact parts, spill runs, Ray tasks, resume, bounded memory.

Every multi-part store is held to the invariants the reader and the sort-last renderer rely on, checked
against recomputations on the whole scene in memory (``check_invariants``); with a complete sample the
out-of-core import must give exactly the in-memory tiling (``split_scene``)."""

from __future__ import annotations

import numpy as np
import pytest

from qg_dist.store import spill as spill_mod
from qg_dist.store import tile_writer
from qg_dist.store.executors import LocalTasks
from qg_dist.store.extents import half_extents
from qg_dist.store.kdtree import AXIS_LEAF, build_kdtree, graft, route_boxes_reference, route_reference
from qg_dist.store.part_tiles import build_part
from qg_dist.store.partition import PartPlan, Sampler
from qg_dist.store.reader import open_store
from qg_dist.store.tile import StatsAccumulator, ghost_pairs, group_by_tile, sigma3_half_extents, split_scene
from qg_dist.store.writer import import_scene

from test_store_io import assert_round_trip, random_scene  # noqa: E402 (same folder)

N, K, PART = 6000, 300, 700  # 6000 rows in parts of <= 1400: several parts, each of several tiles


@pytest.fixture(scope="module")
def scene():
    s = random_scene(5, N, normals=True)
    labels = np.random.default_rng(6).integers(-1, 9, N).astype(np.int32)
    return s, labels


class Recording(LocalTasks):
    """The local executor, keeping every job it ran (to count what each task held)."""

    def __init__(self):
        self.jobs: list = []

    def map(self, fn, jobs, **kw):
        self.jobs += [(fn.__name__, j) for j in jobs]
        return super().map(fn, jobs, **kw)


def check_invariants(st, scene, labels) -> None:
    """What readers and the sort-last renderer rely on, recomputed from the scene in memory."""
    n = len(scene)
    tree, ix = st.tree, st.index
    assert tree.check() is None and st.n_tiles == tree.n_tiles
    assert ix.count.max() <= st.attrs["max_per_tile"] and ix.count.sum() == n
    assert_round_trip(st, scene, labels)  # each Gaussian owned by exactly one tile, values bit for bit
    src = np.arange(n)
    owner = route_reference(tree, scene.positions, src)  # the split planes decide every owner
    tiles, rows = st.locate(src)
    np.testing.assert_array_equal(tiles, owner)
    g_rows, g_tiles = ghost_pairs(tree, scene.positions, scene.scales, src, owner)
    order, present, starts = group_by_tile(owner, tree.n_tiles)
    ref = StatsAccumulator(tree.n_tiles)
    ref.add_sorted(present, starts[:-1], scene.subset(order))
    ref.add_ghosts(g_tiles, scene.positions[g_rows], scene.scales[g_rows])
    nodes = tree.tile_nodes
    np.testing.assert_array_equal(ix.cell_lo, tree.cell_lo[nodes])
    np.testing.assert_array_equal(ix.cell_hi, tree.cell_hi[nodes])
    for name in ("centre_lo", "centre_hi", "bounds_lo", "bounds_hi", "max_scale", "draw_lo", "draw_hi",
                 "draw_max_scale"):
        np.testing.assert_allclose(getattr(ix, name), getattr(ref, name), rtol=0, atol=1e-9, err_msg=name)
    np.testing.assert_array_equal(ix.ghost_count, np.bincount(g_tiles, minlength=tree.n_tiles))
    shared = np.zeros(n, bool)
    shared[g_rows] = True
    for t in range(st.n_tiles):
        tl = st.load_tile(t)
        np.testing.assert_array_equal(tl.source_index, np.flatnonzero(owner == t))
        np.testing.assert_array_equal(rows[tl.source_index], np.arange(len(tl)))
        np.testing.assert_array_equal(tl.shared, shared[tl.source_index])
        want = np.sort(g_rows[g_tiles == t])
        np.testing.assert_array_equal(tl.ghost_index, want)
        np.testing.assert_array_equal(tl.ghosts.sh, scene.sh[want])
        np.testing.assert_array_equal(tl.ghosts.scales, scene.scales[want])


def test_multi_part_store_keeps_every_invariant(scene, tmp_path):
    s, labels = scene
    ex = Recording()
    res = import_scene(s, tmp_path / "c.zarr", max_per_tile=K, labels=labels, block_size=900, part_rows=PART,
                       sample_rows=1000, executor=ex)
    assert res.n_parts >= 4 and res.status == "written"
    st = open_store(tmp_path / "c.zarr")
    check_invariants(st, s, labels)
    assert not (tmp_path / "c.zarr" / spill_mod.SPILL_DIR).exists()  # the spill is gone
    builds = [j for name, j in ex.jobs if name == "build_part"]
    assert len(builds) == res.n_parts and sum(j.own for j in builds) == N
    assert max(j.own for j in builds) <= 2 * PART  # the most rows any task held for its build


def test_complete_sample_gives_exactly_the_in_memory_tiling(scene, tmp_path):
    """With every row in the sample, the sampled top splits as the full build would: the grafted tree,
    tiles, ghosts and index equal split_scene's, though the import went through parts and spill runs."""
    s, labels = scene
    res = import_scene(s, tmp_path / "c.zarr", max_per_tile=K, labels=labels, part_rows=PART, sample_rows=N)
    assert res.n_parts >= 4
    tree, index, tiles = split_scene(s, K, labels=labels)
    st = open_store(tmp_path / "c.zarr")
    for k, v in tree.to_arrays().items():
        np.testing.assert_array_equal(st.tree.to_arrays()[k], v, err_msg=k)
    for name, v in index.to_arrays().items():
        np.testing.assert_array_equal(getattr(st.index, name[5:]), v, err_msg=name)
    for mem in tiles:
        disk = st.load_tile(mem.id)
        np.testing.assert_array_equal(disk.source_index, mem.source_index)
        np.testing.assert_array_equal(disk.labels, mem.labels)
        np.testing.assert_array_equal(disk.ghost_index, mem.ghost_index)
        np.testing.assert_array_equal(disk.shared, mem.shared)


def test_parts_a_sample_misjudged_are_cut_again(scene, tmp_path, monkeypatch):
    """A 2-row sample makes a top of 2 parts of ~N/2 rows, far over the bound: each is cut again from its
    own spill runs until no part holds more than 2 * part_rows; the store is still right."""
    s, labels = scene
    splits = []
    real = PartPlan.split

    def spy(self, part, *a, **kw):
        splits.append((part, self.parts[part].own))
        return real(self, part, *a, **kw)

    monkeypatch.setattr(PartPlan, "split", spy)
    ex = Recording()
    res = import_scene(s, tmp_path / "c.zarr", max_per_tile=K, labels=labels, part_rows=PART, sample_rows=2,
                       executor=ex)
    assert len(splits) >= 3 and any(part != 0 for part, _ in splits)  # parts of parts were cut
    assert all(own > 2 * PART for _, own in splits)  # only oversized parts are cut
    builds = [j for name, j in ex.jobs if name == "build_part"]
    assert len(builds) == res.n_parts and max(j.own for j in builds) <= 2 * PART
    check_invariants(open_store(tmp_path / "c.zarr"), s, labels)


def test_task_memory_is_flat_in_the_scene_size(tmp_path):
    """The rows a task holds are set by part_rows and the block size, not by N: a 4x larger scene gives
    4x the parts, none larger."""
    most = {}
    for n in (3000, 12000):
        ex = Recording()
        res = import_scene(random_scene(n, n, sh_degree=0), tmp_path / f"{n}.zarr", max_per_tile=K,
                           part_rows=PART, block_size=1000, executor=ex)
        builds = [j for name, j in ex.jobs if name == "build_part"]
        most[n] = (max(j.own for j in builds), res.n_parts)
    assert most[3000][0] <= 2 * PART and most[12000][0] <= 2 * PART
    assert most[12000][1] >= 3 * most[3000][1]


def test_run_writer_holds_copies_within_its_budget(tmp_path):
    """The writer's buffers are what it counts (copies, never the caller's arrays: the caller reuses its
    block right after ``add``), they stay within the budget, and each part's runs give its rows back in
    order."""
    store = spill_mod.SpillStore(str(tmp_path / "s"))
    body = spill_mod.body_dtype(1, labels=False, normals=False, extra=[])
    w = spill_mod.RunWriter(store, run_bytes=40_000, budget_bytes=100_000)
    rng = np.random.default_rng(0)
    sent = {p: [] for p in range(12)}
    key = np.zeros(60, spill_mod.KEY_DTYPE)  # one block buffer, reused like a reader's
    for i in range(300):
        p = int(rng.integers(0, 12))
        n = int(rng.integers(1, 60))
        key["source_index"][:n] = np.arange(i * 100, i * 100 + n)
        w.add(p, spill_mod.Rows(key[:n], np.zeros(n, body)))
        sent[p].append(np.arange(i * 100, i * 100 + n))
        key["source_index"] = -7  # overwrite the caller's block
        held = sum(len(b) for b in w.keys.values()) + sum(len(b) for b in w.bodies.values())
        assert held == w.total <= 100_000
    w.close()
    assert w.total == 0 and not w.keys
    for p, srcs in sent.items():
        got = [r.key["source_index"] for r in spill_mod.iter_runs(store, p, body)]
        np.testing.assert_array_equal(np.concatenate(got) if got else np.zeros(0, int),
                                      np.concatenate(srcs) if srcs else np.zeros(0, int))
        assert w.rows.get(p, 0) == sum(len(x) for x in srcs)


def test_interrupted_multi_part_import_resumes_without_redoing_finished_parts(scene, tmp_path, monkeypatch):
    s, labels = scene
    opts = dict(max_per_tile=K, labels=labels, part_rows=PART, block_size=900)
    real = tile_writer.write_rows
    calls = {"n": 0, "limit": None}

    def counting(*args, **kw):
        calls["n"] += 1
        if calls["limit"] is not None and calls["n"] > calls["limit"]:
            raise KeyboardInterrupt("simulated interruption")
        return real(*args, **kw)

    monkeypatch.setattr(tile_writer, "write_rows", counting)
    import_scene(s, tmp_path / "count.zarr", **opts)
    full = calls["n"]
    calls.update(n=0, limit=full // 2)
    with pytest.raises(KeyboardInterrupt):
        import_scene(s, tmp_path / "c.zarr", **opts)
    assert (tmp_path / "c.zarr.partial").exists() and not (tmp_path / "c.zarr").exists()
    calls.update(n=0, limit=None)
    res = import_scene(s, tmp_path / "c.zarr", **opts)
    assert res.status == "resumed" and res.resumed_tiles >= 1
    assert calls["n"] <= full - full // 4  # finished parts and tiles were not written again
    check_invariants(open_store(tmp_path / "c.zarr"), s, labels)


def test_interruption_while_partitioning_restarts_the_plan(scene, tmp_path, monkeypatch):
    s, labels = scene
    real = spill_mod.SpillStore.write
    calls = {"n": 0}

    def failing(self, rel, data):
        if "/runs/" in rel:
            calls["n"] += 1
            if calls["n"] == 3:
                raise OSError("disk full")
        return real(self, rel, data)

    monkeypatch.setattr(spill_mod.SpillStore, "write", failing)
    with pytest.raises(OSError):
        import_scene(s, tmp_path / "c.zarr", max_per_tile=K, labels=labels, part_rows=PART, block_size=900)
    monkeypatch.undo()
    res = import_scene(s, tmp_path / "c.zarr", max_per_tile=K, labels=labels, part_rows=PART, block_size=900)
    assert res.status == "written"
    check_invariants(open_store(tmp_path / "c.zarr"), s, labels)


def test_in_memory_and_file_scenes_give_the_same_store(scene, tmp_path):
    from qg_dist.scene.ply_write import write_ply

    s, labels = scene
    write_ply(tmp_path / "s.ply", s)
    np.save(tmp_path / "l.npy", labels)
    a = import_scene(s, tmp_path / "a.zarr", max_per_tile=K, labels=labels, part_rows=PART, block_size=900)
    b = import_scene(tmp_path / "s.ply", tmp_path / "b.zarr", max_per_tile=K, labels=tmp_path / "l.npy",
                     part_rows=PART, block_size=1300)
    assert a.n_tiles == b.n_tiles
    sa, sb = open_store(tmp_path / "a.zarr"), open_store(tmp_path / "b.zarr")
    np.testing.assert_array_equal(sa.tree.value, sb.tree.value)
    for t in range(sa.n_tiles):
        np.testing.assert_array_equal(sa.load_tile(t).ghost_index, sb.load_tile(t).ghost_index)


# ---------------------------------------------------------------------------------------------------------
# kernels against their references
# ---------------------------------------------------------------------------------------------------------


def test_half_extents_kernel_matches_the_reference():
    rng = np.random.default_rng(0)
    scales = rng.uniform(-9, 3, (50_000, 3)).astype(np.float32)
    quats = rng.normal(size=(50_000, 4)).astype(np.float32)
    quats[:10] = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 2], [1, 1, 0, 0], [0.5, 0.5, 0.5, 0.5]] * 2
    got, want = half_extents(scales, quats), sigma3_half_extents(scales, quats)
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=0)
    assert np.array_equal(got.astype(np.float32), want.astype(np.float32))  # the kd extents: identical
    assert half_extents(scales[:0], quats[:0]).shape == (0, 3)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_route_kernels_match_the_references(seed):
    rng = np.random.default_rng(seed)
    pos = (rng.normal(size=(3000, 3)) * [10, 3, 1]).astype(np.float32)
    pos[:400] = 1.0  # coincident centres: index splits
    tree = build_kdtree(pos, int(rng.integers(5, 80)))
    q = np.concatenate([pos, (rng.normal(size=(2000, 3)) * 15).astype(np.float32)])
    idx = rng.integers(0, 3000, len(q))
    np.testing.assert_array_equal(tree.route(q, idx), route_reference(tree, q, idx))
    lo = q - rng.uniform(0, 2, (len(q), 1))
    hi = q + rng.uniform(0, 2, (len(q), 1))
    lo[:50] = hi[:50] = q[:50]
    r, t = tree.route_boxes(lo, hi, idx)
    r2, t2 = route_boxes_reference(tree, lo, hi, idx)
    assert np.all(np.diff(r) >= 0)
    a, b = np.lexsort((t, r)), np.lexsort((t2, r2))
    np.testing.assert_array_equal(r[a], r2[b])
    np.testing.assert_array_equal(t[a], t2[b])


def test_graft_of_exact_subtrees_equals_the_full_build():
    rng = np.random.default_rng(3)
    pos = (rng.normal(size=(4000, 3)) * [10, 3, 1]).astype(np.float32)
    ext = rng.uniform(0.01, 0.5, (4000, 3)).astype(np.float32)
    full = build_kdtree(pos, 90, extents=ext)
    top = build_kdtree(pos, 700, extents=ext)
    leaf = top.route(pos, np.arange(4000))
    nodes = top.tile_nodes
    subs = [build_kdtree(pos[leaf == t], 90, extents=ext[leaf == t], index=np.flatnonzero(leaf == t),
                         cell=(top.cell_lo[nodes[t]], top.cell_hi[nodes[t]])) for t in range(top.n_tiles)]
    g = graft(top, subs)
    assert g.check() is None
    for k, v in full.to_arrays().items():
        np.testing.assert_array_equal(g.to_arrays()[k], v, err_msg=k)
    assert np.all(g.axis[g.tile >= 0] == AXIS_LEAF)


def test_sampler_is_uniform_bounded_and_deterministic():
    a, b = Sampler(1000), Sampler(1000)
    for lo in range(0, 100_000, 7000):
        src = np.arange(lo, min(lo + 7000, 100_000))
        for s in (a, b):
            keys = np.zeros(len(src), spill_mod.KEY_DTYPE)
            keys["source_index"] = src
            s.add(keys[s.select(src)])
    ka, kb = a.keys(), b.keys()
    assert 250 <= len(ka) <= 1000 and not a.complete
    np.testing.assert_array_equal(ka["source_index"], kb["source_index"])
    counts = np.bincount(ka["source_index"] // 10_000, minlength=10)  # spread over the whole file
    assert counts.min() >= 0.5 * counts.mean()


def test_build_part_reuses_its_saved_subtree(tmp_path, scene):
    """A re-run task returns what the first run saved (resume, Ray retries) instead of rebuilding."""
    s, _ = scene
    from qg_dist.store.part_tiles import BuildJob
    from qg_dist.store.spill import SpillStore, body_dtype, rows_of_block

    spill = SpillStore(str(tmp_path / "st"))
    rows = rows_of_block(s, 0, None, body_dtype(4, labels=False, normals=True, extra=["confidence"]))
    cell = (s.positions.min(0).astype(np.float64), s.positions.max(0).astype(np.float64))
    job = BuildJob(0, None, cell, N, K, spill, keys=rows.key)
    first = build_part(job)
    job.keys = rows.key[:10]  # would fail if it were read again
    again = build_part(job)
    for k in first:
        np.testing.assert_array_equal(first[k], again[k])
    np.testing.assert_array_equal(first["kd_value"], build_kdtree(s.positions, K, extents=sigma3_half_extents(
        s.scales, s.quats)).value)


# ---------------------------------------------------------------------------------------------------------
# through the product: renders and query ids on a multi-part store equal the monolithic ones
# ---------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def city_parts_store(city_small, tmp_path_factory):
    """city_small (60k Gaussians) imported as 8+ parts with a sampled top."""
    out = tmp_path_factory.mktemp("parts") / "city.zarr"
    res = import_scene(city_small / "scene.ply", out, max_per_tile=6000, labels=city_small / "labels.npy",
                       part_rows=6000, sample_rows=4000, block_size=20_000)
    assert res.n_parts >= 8 and open_store(out).n_tiles >= 10
    return out


def test_render_through_a_multi_part_store_matches_the_scene(city_small, city_parts_store, tmp_path):
    from qg_dist.cli.main import main

    args = ["--cameras", str(city_small / "cameras.json"), "--every", "25", "--format", "npz"]
    assert main(["render", str(city_small / "scene.ply"), *args, "--out", str(tmp_path / "mono")]) == 0
    assert main(["render", str(city_parts_store), *args, "--out", str(tmp_path / "tiles")]) == 0
    files = sorted((tmp_path / "mono").glob("*.npz"))
    assert len(files) >= 3
    for f in files:
        a, b = np.load(f), np.load(tmp_path / "tiles" / f.name)
        assert (a["max_id"] == b["max_id"]).mean() >= 0.995
        np.testing.assert_allclose(b["rgb"], a["rgb"], atol=0.02)


def test_query_ids_on_a_multi_part_store_equal_the_scene(city_small, city_parts_store, tmp_path):
    import pyarrow.parquet as pq

    from qg_dist.cli.main import main

    q = tmp_path / "q.txt"
    q.write_text("teal car\norange bench\nfountain\ncar\n")
    common = ["--queries", str(q), "--views", "6", "--cameras", str(city_small / "cameras.json"),
              "--instances", str(city_small / "instances.json")]
    assert main(["batch", str(city_small / "scene.ply"), *common, "--out", str(tmp_path / "mono")]) == 0
    assert main(["batch", str(city_parts_store), *common, "--out", str(tmp_path / "tiles")]) == 0
    a = pq.read_table(tmp_path / "mono" / "instances.parquet").to_pylist()
    b = pq.read_table(tmp_path / "tiles" / "instances.parquet").to_pylist()
    assert [r["query"] for r in a] == [r["query"] for r in b] and len(a) >= 3
    for ra, rb in zip(a, b):
        np.testing.assert_array_equal(ra["gaussian_ids"], rb["gaussian_ids"])


def test_cli_tile_parts_options_are_checked(tmp_path, capsys):
    from qg_dist.cli.main import main
    from qg_dist.scene.ply_write import write_ply

    write_ply(tmp_path / "s.ply", random_scene(4, 3000, sh_degree=0))
    assert main(["tile", str(tmp_path / "s.ply"), "--out", str(tmp_path / "a.zarr"), "--part-rows", "0"]) == 2
    assert main(["tile", str(tmp_path / "s.ply"), "--out", str(tmp_path / "b.zarr"), "--address", "auto"]) == 2
    assert "--address needs --executor ray" in capsys.readouterr().err
    assert main(["tile", str(tmp_path / "s.ply"), "--out", str(tmp_path / "c.zarr"), "--max-per-tile", "200",
                 "--part-rows", "400"]) == 0
    assert "parts on local" in capsys.readouterr().out
    assert open_store(tmp_path / "c.zarr").attrs["n_parts"] >= 3


def test_category_query_on_a_store_equals_the_scene(city_small, city_parts_store, tmp_path):
    """A category query's instances run on threads (util/threads.py) that read the store's tiles through its
    shared LRU and positions memo: the same instances as on the scene."""
    import pyarrow.parquet as pq

    from qg_dist.cli.main import main

    common = ["--views", "6", "--cameras", str(city_small / "cameras.json"),
              "--instances", str(city_small / "instances.json"), "--multi"]
    for cat in ("building", "tree"):
        assert main(["query", str(city_small / "scene.ply"), cat, *common, "--out", str(tmp_path / f"m-{cat}")]) == 0
        assert main(["query", str(city_parts_store), cat, *common, "--out", str(tmp_path / f"t-{cat}")]) == 0
        a = pq.read_table(tmp_path / f"m-{cat}" / "instances.parquet").to_pylist()
        b = pq.read_table(tmp_path / f"t-{cat}" / "instances.parquet").to_pylist()
        assert len(a) == len(b) >= 2
        for ra, rb in zip(a, b):
            np.testing.assert_array_equal(ra["gaussian_ids"], rb["gaussian_ids"])
