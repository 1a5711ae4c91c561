"""The zarr v3 tile store: bit-exact round trip, ids, atomic and resumable import, damage, fsspec, other readers."""

import argparse
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from qg_dist.errors import QGInputError
from qg_dist.scene.model import GaussianScene
from qg_dist.scene.ply_write import write_ply
from qg_dist.store import schema, tile_writer
from qg_dist.store.reader import is_tile_store, open_store
from qg_dist.store.tile import sigma3_half_extents
from qg_dist.store.writer import import_scene

N, K = 3000, 400


def random_scene(seed: int, n: int, *, sh_degree: int = 1, normals: bool = False) -> GaussianScene:
    rng = np.random.default_rng(seed)
    f = np.float32
    return GaussianScene(
        positions=(rng.normal(size=(n, 3)) * [20, 10, 3]).astype(f),
        scales=rng.uniform(-3, -1, (n, 3)).astype(f),
        quats=rng.normal(size=(n, 4)).astype(f),
        opacity=rng.normal(0, 2, n).astype(f),
        sh=rng.normal(0, 0.5, (n, (sh_degree + 1) ** 2, 3)).astype(f),
        normals=rng.normal(size=(n, 3)).astype(f) if normals else None,
        extra={"confidence": rng.uniform(size=n).astype(f)},
    )


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene")
    scene = random_scene(0, N, normals=True)
    write_ply(d / "scene.ply", scene)
    labels = np.random.default_rng(1).integers(-1, 7, N).astype(np.int32)
    np.save(d / "labels.npy", labels)
    return d / "scene.ply", d / "labels.npy", scene, labels


@pytest.fixture(scope="module")
def store(scene_file, tmp_path_factory):
    ply, lab, _, _ = scene_file
    out = tmp_path_factory.mktemp("store") / "city.zarr"
    res = import_scene(ply, out, max_per_tile=K, labels=lab, block_size=700)
    assert res.status == "written" and res.n_gaussians == N
    return out


def _all_tiles(st):
    return [st.load_tile(t) for t in range(st.n_tiles)]


def assert_round_trip(st, scene: GaussianScene, labels=None) -> None:
    """Tiles concatenated and re-sorted by source_index equal the input, bit for bit."""
    tiles = _all_tiles(st)
    src = np.concatenate([t.source_index for t in tiles])
    assert np.array_equal(np.sort(src), np.arange(len(scene)))  # every Gaussian in exactly one tile
    back = np.argsort(src)
    for name in ("positions", "scales", "quats", "opacity", "sh"):
        got = np.concatenate([getattr(t.scene, name) for t in tiles])[back]
        want = getattr(scene, name)
        assert got.dtype == want.dtype and np.array_equal(got.view(np.uint32), want.view(np.uint32)), name
    if scene.normals is not None:
        got = np.concatenate([t.scene.normals for t in tiles])[back]
        assert np.array_equal(got.view(np.uint32), scene.normals.view(np.uint32))
    for name, col in scene.extra.items():
        got = np.concatenate([t.scene.extra[name] for t in tiles])[back]
        assert np.array_equal(got.view(np.uint32), col.view(np.uint32))
    if labels is not None:
        assert np.array_equal(np.concatenate([t.labels for t in tiles])[back], labels)


def test_round_trip_is_bit_exact_with_ids_labels_normals_extra(store, scene_file):
    _, _, scene, labels = scene_file
    st = open_store(store)
    assert st.n_gaussians == N and st.n_tiles >= 8 and st.has_labels and st.sh_degree == 1
    assert st.index.count.max() <= K and st.index.count.sum() == N
    assert_round_trip(st, scene, labels)


def test_tiles_hold_their_cells_and_bounds_and_ids_increase(store, scene_file):
    _, _, scene, _ = scene_file
    st = open_store(store)
    ix = st.index
    for t in _all_tiles(st):
        s = t.scene
        assert np.all(np.diff(t.source_index) > 0) and len(t) == ix.count[t.id]
        assert np.array_equal(s.positions, scene.positions[t.source_index])
        assert np.all(s.positions >= ix.cell_lo[t.id]) and np.all(s.positions <= ix.cell_hi[t.id])
        assert np.allclose(s.positions.min(0), ix.centre_lo[t.id]) and np.allclose(s.positions.max(0), ix.centre_hi[t.id])
        half = sigma3_half_extents(s.scales, s.quats)
        assert np.all(s.positions - half >= ix.bounds_lo[t.id] - 1e-9)
        assert np.all(s.positions + half <= ix.bounds_hi[t.id] + 1e-9)
        assert np.isclose(ix.max_scale[t.id], np.exp(s.scales.max()))
    # the owner/row index maps every input vertex to its tile row
    ids = np.array([0, 17, N - 1, 17, 1234])
    tiles, rows = st.locate(ids)
    for i, t, r in zip(ids, tiles, rows):
        assert st.load_tile(t).source_index[r] == i
    assert np.array_equal(st.positions_of(ids), scene.positions[ids])


def test_rerun_is_up_to_date_and_a_different_import_needs_overwrite(store, scene_file):
    ply, lab, _, _ = scene_file
    assert import_scene(ply, store, max_per_tile=K, labels=lab).status == "up to date"
    with pytest.raises(QGInputError, match="already exists"):
        import_scene(ply, store, max_per_tile=K // 2, labels=lab)


def test_overwrite_replaces_a_store(tmp_path, scene_file):
    ply, _, scene, _ = scene_file
    out = tmp_path / "s.zarr"
    import_scene(ply, out, max_per_tile=1000)
    res = import_scene(ply, out, max_per_tile=250, overwrite=True)
    st = open_store(out)
    assert res.status == "written" and st.index.count.max() <= 250 and not st.has_labels
    assert sorted(os.listdir(tmp_path)) == ["s.zarr"]
    assert_round_trip(st, scene)


def test_interrupted_import_leaves_no_complete_store_and_resumes(tmp_path, scene_file, monkeypatch):
    ply, lab, scene, labels = scene_file
    out = tmp_path / "city.zarr"
    real = tile_writer.write_rows
    calls = {"n": 0, "limit": None}

    def failing(*args, **kw):
        calls["n"] += 1
        if calls["limit"] is not None and calls["n"] > calls["limit"]:
            raise KeyboardInterrupt("simulated interruption")
        return real(*args, **kw)

    monkeypatch.setattr(tile_writer, "write_rows", failing)
    import_scene(ply, tmp_path / "count.zarr", max_per_tile=K, labels=lab, block_size=500)
    calls.update(n=0, limit=3 * calls["n"] // 4)  # interrupt three quarters of the way through

    monkeypatch.setattr(tile_writer, "write_rows", failing)
    with pytest.raises(KeyboardInterrupt):
        import_scene(ply, out, max_per_tile=K, labels=lab, block_size=500)
    assert not out.exists() and (tmp_path / "city.zarr.partial").exists()
    with pytest.raises(QGInputError, match="interrupted"):
        open_store(out)
    with pytest.raises(QGInputError, match="incomplete"):
        open_store(tmp_path / "city.zarr.partial")
    assert is_tile_store(out)

    monkeypatch.setattr(tile_writer, "write_rows", real)
    res = import_scene(ply, out, max_per_tile=K, labels=lab, block_size=500)
    assert res.status == "resumed" and res.resumed_tiles >= 1
    assert not (tmp_path / "city.zarr.partial").exists()
    assert_round_trip(open_store(out), scene, labels)


def test_interrupted_import_with_other_settings_restarts_cleanly(tmp_path, scene_file, monkeypatch):
    ply, _, scene, _ = scene_file
    out = tmp_path / "city.zarr"
    monkeypatch.setattr(tile_writer, "write_rows", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("disk full")))
    with pytest.raises(RuntimeError):
        import_scene(ply, out, max_per_tile=K)
    monkeypatch.undo()
    res = import_scene(ply, out, max_per_tile=K // 2)  # another K: the partial plan is not reused
    assert res.status == "written" and open_store(out).index.count.max() <= K // 2
    assert_round_trip(open_store(out), scene)


@pytest.fixture
def store_copy(store, tmp_path):
    dst = tmp_path / "copy.zarr"
    shutil.copytree(store, dst)
    return dst


def _chunk_files(root: Path, tile: int, array: str) -> list[Path]:
    return sorted(p for p in (root / "tiles" / str(tile) / array / "c").rglob("*") if p.is_file())


def test_missing_chunk_is_a_clear_error_naming_the_tile(store_copy):
    _chunk_files(store_copy, 3, "sh")[0].unlink()
    st = open_store(store_copy)
    st.load_tile(2)  # the others still load
    with pytest.raises(QGInputError, match=r"tiles/3.*tile 3: array sh has \d+ of its \d+ chunks"):
        st.load_tile(3)


def test_damaged_chunk_fails_its_checksum_with_the_tile_named(store_copy):
    f = _chunk_files(store_copy, 5, "positions")[0]
    b = bytearray(f.read_bytes())
    b[len(b) // 2] ^= 0x40
    f.write_bytes(bytes(b))
    with pytest.raises(QGInputError, match=r"tiles/5.*tile 5: array positions cannot be read"):
        open_store(store_copy).load_tile(5)


def test_missing_tile_folder_is_named(store_copy):
    shutil.rmtree(store_copy / "tiles" / "4")
    with pytest.raises(QGInputError, match="tiles/4: tile 4 is missing"):
        open_store(store_copy).load_tile(4)


def test_opening_things_that_are_not_stores(tmp_path, store_copy):
    with pytest.raises(QGInputError, match="no tile store"):
        open_store(tmp_path / "nothing.zarr")
    import zarr

    zarr.open_group(str(tmp_path / "plain.zarr"), mode="w")
    with pytest.raises(QGInputError, match="not a qg tile store"):
        open_store(tmp_path / "plain.zarr")
    meta = json.loads((store_copy / "zarr.json").read_text())
    meta["attributes"][schema.ROOT_ATTR]["version"] = 99
    (store_copy / "zarr.json").write_text(json.dumps(meta))
    with pytest.raises(QGInputError, match="v99"):
        open_store(store_copy)


def test_tile_out_of_range(store):
    st = open_store(store)
    with pytest.raises(QGInputError, match="does not exist"):
        st.load_tile(st.n_tiles)


def test_bad_inputs_are_one_line_errors(tmp_path, scene_file):
    ply, _, _, _ = scene_file
    with pytest.raises(QGInputError, match="labels for a scene"):
        import_scene(ply, tmp_path / "a.zarr", labels=np.zeros(5, np.int32))
    with pytest.raises(QGInputError, match="max-per-tile"):
        import_scene(ply, tmp_path / "b.zarr", max_per_tile=0)
    with pytest.raises(QGInputError, match="not found"):
        import_scene(tmp_path / "missing.ply", tmp_path / "c.zarr")
    (tmp_path / "notastore").mkdir()
    (tmp_path / "notastore" / "keep.txt").write_text("x")
    with pytest.raises(QGInputError, match="not a tile store"):
        import_scene(ply, tmp_path / "notastore")


@pytest.mark.parametrize("url", ["memory://qg-tests/{name}/city.zarr", "file://{tmp}/city.zarr"])
def test_fsspec_urls(url, tmp_path, request):
    import fsspec

    url = url.format(name=request.node.name.replace("[", "_").replace("]", "").replace("/", "_"), tmp=tmp_path)
    scene = random_scene(3, 1500, sh_degree=0)
    res = import_scene(scene, url, max_per_tile=200, block_size=400)
    assert res.status == "written"
    fs, path = fsspec.core.url_to_fs(url)
    assert fs.exists(f"{path}/zarr.json") and not fs.exists(f"{path}{schema.PARTIAL_SUFFIX}")
    st = open_store(url)
    assert st.n_tiles == 8
    assert_round_trip(st, scene)
    assert import_scene(scene, url, max_per_tile=200).status == "up to date"
    if url.startswith("memory://"):
        fs.rm(path, recursive=True)


def test_an_independent_reader_decodes_a_tile_from_zarr_json_and_chunk_files(store, scene_file):
    """No zarr-python: parse the v3 metadata, undo crc32c and blosc, reassemble the chunks."""
    import google_crc32c
    import numcodecs

    _, _, scene, _ = scene_file
    adir = Path(store) / "tiles" / "2" / "positions"
    meta = json.loads((adir / "zarr.json").read_text())
    assert meta["zarr_format"] == 3 and meta["node_type"] == "array" and meta["data_type"] == "float32"
    assert [c["name"] for c in meta["codecs"]] == ["bytes", "blosc", "crc32c"]
    assert meta["chunk_key_encoding"] == {"name": "default", "configuration": {"separator": "/"}}
    n, width = meta["shape"]
    rows = meta["chunk_grid"]["configuration"]["chunk_shape"][0]
    out = np.empty((n, width), "<f4")
    for ci in range(-(-n // rows)):
        raw = (adir / "c" / str(ci) / "0").read_bytes()
        body, crc = raw[:-4], raw[-4:]
        assert google_crc32c.value(body).to_bytes(4, "little") == crc
        chunk = np.frombuffer(numcodecs.Blosc().decode(body), "<f4").reshape(rows, width)
        out[ci * rows: (ci + 1) * rows] = chunk[: n - ci * rows]
    src_meta = json.loads((adir.parent / "source_index" / "zarr.json").read_text())
    assert src_meta["data_type"] == "int64"
    st = open_store(store)
    assert np.array_equal(out, scene.positions[st.load_tile(2).source_index])


def test_tensorstore_reads_a_tile(store, scene_file):
    ts = pytest.importorskip("tensorstore")
    _, _, scene, _ = scene_file
    st = open_store(store)
    spec = {"driver": "zarr3", "kvstore": {"driver": "file", "path": str(Path(store) / "tiles" / "1" / "positions")}}
    pos = ts.open(spec, read=True).result().read().result()
    src = ts.open({**spec, "kvstore": {"driver": "file", "path": str(Path(store) / "tiles" / "1" / "source_index")}},
                  read=True).result().read().result()
    assert np.array_equal(src, st.load_tile(1).source_index)
    assert np.array_equal(pos, scene.positions[src])
    owner = ts.open({**spec, "kvstore": {"driver": "file", "path": str(Path(store) / "index" / "owner")}},
                    read=True).result().read().result()
    assert np.array_equal(np.flatnonzero(owner == 1), src)


def test_cli_tile(tmp_path, scene_file, capsys):
    from qg_dist.cli import tile as cli_tile

    ply, lab, scene, _ = scene_file
    p = argparse.ArgumentParser()
    cli_tile.add_parser(p.add_subparsers())
    args = p.parse_args(["tile", str(ply), "--out", str(tmp_path / "c.zarr"), "--max-per-tile", "500",
                         "--labels", str(lab)])
    assert args.run(args) == 0
    assert "tiled 3,000 Gaussians into 8 tiles" in capsys.readouterr().out
    assert open_store(tmp_path / "c.zarr").has_labels
    args = p.parse_args(["tile", str(ply), "--out", str(tmp_path / "d.zarr"), "--max-per-tile", "0"])
    with pytest.raises(QGInputError, match="max-per-tile"):
        args.run(args)
    with pytest.raises(QGInputError, match="KEY=VALUE"):
        cli_tile.parse_storage_options(["novalue"])
    assert cli_tile.parse_storage_options(["anon=true", "endpoint_url=http://x"]) == {"anon": True,
                                                                                     "endpoint_url": "http://x"}


def test_store_tiles_and_ghosts_match_the_in_memory_tiling(store, scene_file):
    from qg_dist.store.tile import split_scene

    _, _, scene, labels = scene_file
    tree, index, tiles = split_scene(scene, K, labels=labels)
    st = open_store(store)
    assert np.array_equal(st.tree.value, tree.value) and np.array_equal(st.index.ghost_count, index.ghost_count)
    for mem in tiles:
        disk = st.load_tile(mem.id)
        assert np.array_equal(disk.source_index, mem.source_index)
        assert np.array_equal(disk.ghost_index, mem.ghost_index) and np.array_equal(disk.shared, mem.shared)
        assert np.array_equal(disk.ghosts.sh, mem.ghosts.sh) and np.array_equal(disk.clip_lo, mem.clip_lo)
    for name in ("draw_lo", "draw_hi", "draw_max_scale", "bounds_lo", "centre_hi"):
        assert np.allclose(getattr(st.index, name), getattr(index, name)), name


def test_lru_keeps_its_budget_in_bytes_and_never_keeps_what_cannot_fit():
    from qg_dist.util.lru import LRU

    lru, loads = LRU(3000), []

    def load(k):
        loads.append(k)
        return np.zeros(1000, np.uint8) if k != "big" else np.zeros(5000, np.uint8)

    for k in ("a", "b", "c", "a", "d"):
        lru.get(k, lambda k=k: load(k))
    assert loads == ["a", "b", "c", "d"] and lru.bytes == 3000  # "a" was a hit; "b" was evicted for "d"
    assert (lru.hits, lru.misses) == (1, 4) and lru.peek("b") is None and lru.peek("a") is not None
    lru.get("b", lambda: load("b"))
    assert loads[-1] == "b" and lru.bytes == 3000
    big = lru.get("big", lambda: load("big"))  # larger than the whole budget: returned, not kept
    assert big.nbytes == 5000 and "big" not in lru and lru.bytes == 3000
    counted = LRU(2, size=lambda v: 1)  # a budget in items (a tile actor's cache)
    for k in "xyz":
        counted.put(k, object())
    assert len(counted) == 2 and "x" not in counted


def test_subset_memo_answers_subsets_of_the_last_set_only():
    from qg_dist.util.lru import SubsetMemo

    memo = SubsetMemo(1 << 20)
    ids = np.array([3, 8, 20, 41], np.int64)
    memo.put(ids, ids * 10, ids.astype(np.int32) + 1)
    a, b = memo.get(np.array([41, 3, 3, 20]))  # any order, repeats
    np.testing.assert_array_equal(a, [410, 30, 30, 200])
    np.testing.assert_array_equal(b, [42, 4, 4, 21])
    assert memo.get(np.array([3, 9])) is None and memo.get(np.array([99])) is None
    assert memo.get(np.zeros(0, np.int64)) is None
    small = SubsetMemo(40)  # 4 ids x (8 + 8) bytes do not fit: nothing kept
    small.put(ids, ids * 10)
    assert small.get(ids[:1]) is None
