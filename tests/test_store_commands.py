"""Every command that takes a SCENE also takes a STORE: `qg render STORE`, `qg query/batch STORE`, the
positions source (ArrayPositions / StorePositions), gathering rows from tiles, the tile LRU, and the
one-line errors for a path that is not a (complete) store."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from qg_dist.cli.main import main
from qg_dist.query.positions import ArrayPositions
from qg_dist.store.positions import StorePositions
from qg_dist.scene.io import load_scene
from qg_dist.store import import_scene, open_store

QUERIES = ["teal car", "orange bench", "fountain", "car"]


@pytest.fixture(scope="module")
def city_store(city_small, tmp_path_factory):
    """city_small (60k Gaussians) tiled with its labels into >= 8 tiles."""
    out = tmp_path_factory.mktemp("store") / "city.zarr"
    import_scene(city_small / "scene.ply", out, max_per_tile=6000, labels=city_small / "labels.npy")
    store = open_store(out)
    assert store.n_tiles >= 8 and store.has_labels
    return out


def test_store_positions_match_the_array(city_small, city_store):
    scene = load_scene(city_small / "scene.ply")
    arr, st = ArrayPositions(scene.positions), StorePositions(open_store(city_store))
    assert len(st) == len(arr) == len(scene)
    rng = np.random.default_rng(0)
    ids = rng.integers(0, len(scene), 500)  # any order, repeats
    np.testing.assert_array_equal(st.take(ids), arr.take(ids))
    lo, hi = np.quantile(scene.positions, 0.3, axis=0), np.quantile(scene.positions, 0.45, axis=0)
    got_ids, got_pos = st.in_box_positions(lo, hi)
    np.testing.assert_array_equal(got_ids, arr.in_box(lo, hi))
    np.testing.assert_array_equal(got_pos, scene.positions[got_ids])
    assert len(st.tiles_meeting(lo, hi)) < open_store(city_store).n_tiles  # a small box reads few tiles
    small = StorePositions(open_store(city_store), cache_bytes=1)  # nothing cached: same answers
    np.testing.assert_array_equal(small.take(ids), arr.take(ids))
    assert len(small.sample(1000)) >= 900


def test_subset_lookups_come_from_the_memo_and_agree(city_small, city_store):
    """A query takes all its candidates, then subsets: those skip the id index (locate and take memos)
    and give what a fresh store gives; ids outside the memo are located again."""
    scene = load_scene(city_small / "scene.ply")
    rng = np.random.default_rng(3)
    big = rng.choice(len(scene), 2000, replace=False)
    sub = rng.permutation(np.concatenate([big[:300], big[:50]]))  # any order, repeats
    store = open_store(city_store)
    st = StorePositions(store)
    np.testing.assert_array_equal(st.take(big), scene.positions[big])
    calls = []
    index_column = store._index_column
    store._index_column = lambda name, uniq: calls.append(name) or index_column(name, uniq)
    np.testing.assert_array_equal(st.take(sub), scene.positions[sub])
    np.testing.assert_array_equal(np.c_[store.locate(sub)], np.c_[open_store(city_store).locate(sub)])
    assert calls == []  # both answered from the memos
    other = np.setdiff1d(np.arange(len(scene)), big)[:40]
    np.testing.assert_array_equal(st.take(other), scene.positions[other])
    assert calls == ["owner", "row"]
    np.testing.assert_array_equal(st.take(np.zeros(0, np.int64)), np.zeros((0, 3), np.float32))


def test_gather_keeps_input_order_of_ids(city_small, city_store):
    from qg_dist.store.gather import gather_labels, gather_scene

    scene = load_scene(city_small / "scene.ply")
    labels = np.load(city_small / "labels.npy")
    ids = np.random.default_rng(1).permutation(len(scene))[:300]
    store = open_store(city_store)
    sub = gather_scene(store, ids)  # only the chunks holding the rows are read
    ref = scene.subset(ids)
    for name in ("positions", "scales", "quats", "opacity", "sh"):
        np.testing.assert_array_equal(getattr(sub, name), getattr(ref, name))
    from qg_dist.sortlast.cache import TileCache

    cache = TileCache(store, 1 << 30)
    for t in range(0, store.n_tiles, 2):  # half the tiles in memory, half read row by row
        cache.load(t)
    mixed = gather_scene(store, np.r_[ids, ids[:7]], cached=cache.peek)
    for name in ("positions", "scales", "quats", "opacity", "sh"):
        np.testing.assert_array_equal(getattr(mixed, name), getattr(scene.subset(np.r_[ids, ids[:7]]), name))
    np.testing.assert_array_equal(gather_labels(store, ids), labels[ids])


def test_tile_cache_stays_within_budget(city_store):
    from qg_dist.sortlast.cache import TileCache, tile_nbytes

    store = open_store(city_store)
    one = tile_nbytes(store.load_tile(0))
    cache = TileCache(store, budget_bytes=int(2.5 * one))
    for t in [0, 1, 2, 0, 3, 0, 1]:
        assert cache.load(t).id == t
        assert cache.bytes <= cache.budget
    assert cache.hits >= 1 and len(cache.lru) <= 3


def test_render_store_matches_the_scene(city_small, city_store, tmp_path):
    cams = str(city_small / "cameras.json")
    args = ["--cameras", cams, "--every", "25", "--format", "npz"]
    assert main(["render", str(city_small / "scene.ply"), *args, "--out", str(tmp_path / "mono")]) == 0
    assert main(["render", str(city_store), *args, "--out", str(tmp_path / "tiles"), "--tile-cache-mb", "1"]) == 0
    files = sorted((tmp_path / "mono").glob("*.npz"))
    assert len(files) >= 3
    for f in files:
        a, b = np.load(f), np.load(tmp_path / "tiles" / f.name)
        assert (a["max_id"] == b["max_id"]).mean() >= 0.995  # the tolerance (measured: identical)
        np.testing.assert_allclose(b["rgb"], a["rgb"], atol=0.02)


def test_query_store_gives_the_scene_ids(city_small, city_store, tmp_path):
    q = tmp_path / "q.txt"
    q.write_text("\n".join(QUERIES) + "\n")
    common = ["--queries", str(q), "--views", "6", "--cameras", str(city_small / "cameras.json"),
              "--instances", str(city_small / "instances.json")]
    assert main(["batch", str(city_small / "scene.ply"), *common, "--out", str(tmp_path / "mono")]) == 0
    assert main(["batch", str(city_store), *common, "--out", str(tmp_path / "tiles")]) == 0
    a = pq.read_table(tmp_path / "mono" / "instances.parquet").to_pylist()
    b = pq.read_table(tmp_path / "tiles" / "instances.parquet").to_pylist()
    assert [r["query"] for r in a] == [r["query"] for r in b] and len(a) >= 3
    for ra, rb in zip(a, b):  # identical ids (stricter than the 99.5%-of-pixels tolerance)
        np.testing.assert_array_equal(ra["gaussian_ids"], rb["gaussian_ids"])
        np.testing.assert_allclose(rb["centroid"], ra["centroid"])
        assert ra["score"] == pytest.approx(rb["score"])
    pa_ = load_scene(tmp_path / "mono" / "car" / "instance_0.ply")
    pb = load_scene(tmp_path / "tiles" / "car" / "instance_0.ply")
    np.testing.assert_array_equal(pb.positions, pa_.positions)
    np.testing.assert_array_equal(pb.sh, pa_.sh)
    assert (tmp_path / "tiles" / "car" / "preview.png").stat().st_size > 1000
    assert json.loads((tmp_path / "tiles" / "run.json").read_text())["n_gaussians"] == 60_000


@pytest.mark.parametrize("case", ["empty-dir", "missing", "partial", "plain-zarr", "no-labels"])
@pytest.mark.parametrize("cmd", ["render", "query"])
def test_store_that_is_not_a_store_is_one_line_exit_2(city_small, city_store, tmp_path, capsys, case, cmd):
    path = tmp_path / "x.zarr"
    expect = {"empty-dir": "no tile store", "missing": "no tile store", "partial": "incomplete",
              "plain-zarr": "not a qg tile store", "no-labels": "labels"}[case]
    if case == "empty-dir":
        path = tmp_path / "folder"
        path.mkdir()
    elif case == "partial":
        shutil.copytree(city_store, str(path) + ".partial")
    elif case == "plain-zarr":
        import zarr

        zarr.open_group(str(path), mode="w", zarr_format=3)
    elif case == "no-labels":
        if cmd == "render":
            pytest.skip("render needs no labels")
        import_scene(city_small / "scene.ply", path, max_per_tile=20_000)
    argv = {"render": ["render", str(path), "--cameras", str(city_small / "cameras.json"), "--every", "40"],
            "query": ["query", str(path), "car", "--instances", str(city_small / "instances.json"),
                      "--cameras", str(city_small / "cameras.json"), "--views", "1"]}[cmd]
    rc = main(argv + ["--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and expect in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1


def test_eval_on_a_store_matches_eval_on_the_scene(indoor_small, tmp_path, capsys):
    """qg eval STORE: 2D IoU through the tiles, ground truth from the store's labels; same figures as on
    the scene (plain 3D IoU exactly; 2D IoU to the odd threshold pixel)."""
    import pyarrow.parquet as pq

    from qg_dist.cli.main import main
    from qg_dist.store.writer import import_scene

    store = tmp_path / "s.zarr"
    import_scene(str(indoor_small / "scene.ply"), str(store), max_per_tile=4000, labels=str(indoor_small / "labels.npy"))
    res = tmp_path / "res"
    assert main(["query", str(indoor_small / "scene.ply"), "navy vase", "--out", str(res), "--views", "8"]) == 0
    common = ["--cameras", str(indoor_small / "cameras.json"), "--instances", str(indoor_small / "instances.json"),
              "--results", str(res)]
    assert main(["eval", str(indoor_small / "scene.ply"), *common]) == 0
    on_scene = pq.read_table(res / "eval.parquet").to_pylist()[0]
    assert main(["eval", str(store), *common]) == 0
    on_store = pq.read_table(res / "eval.parquet").to_pylist()[0]
    assert "visibility-weighted" in capsys.readouterr().out
    assert on_store["gt_gaussians"] == on_scene["gt_gaussians"] > 0
    assert on_store["iou_3d"] == on_scene["iou_3d"]
    assert abs(on_store["iou_2d"] - on_scene["iou_2d"]) < 0.01 and on_scene["iou_2d"] > 0.8
    assert main(["eval", str(store), *common, "--labels", str(indoor_small / "labels.npy")]) == 2
