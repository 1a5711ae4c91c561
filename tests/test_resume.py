"""Persisted views and per-(query, view) candidates: a killed driver resumes, a second job starts warm,
and a changed input never reads a stale entry."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from qg_dist.cli.main import main

QUERIES = "navy vase\nsilver bowl\n"


def _ids(out):
    return [np.asarray(r["gaussian_ids"]) for r in pq.read_table(out / "instances.parquet").to_pylist()]


def _cache_stats(out):
    return json.loads((out / "run.json").read_text())["run_cache"]


@pytest.fixture()
def job(indoor_small, tmp_path):
    q = tmp_path / "q.txt"
    q.write_text(QUERIES)
    return ["batch", str(indoor_small / "scene.ply"), "--queries", str(q), "--views", "8", "--view-batch", "2"]


def test_rerun_loads_everything_and_gives_the_same_ids(job, tmp_path):
    out = tmp_path / "o"
    assert main(job + ["--out", str(out)]) == 0
    first = _cache_stats(out)
    assert first["views_rendered"] == 8 and first["candidates_computed"] == 16 and first["candidates_loaded"] == 0
    assert main(job + ["--out", str(out)]) == 0
    again = _cache_stats(out)
    assert again["views_rendered"] == 0 and again["candidates_computed"] == 0 and again["candidates_loaded"] == 16
    assert main(job + ["--out", str(tmp_path / "plain"), "--no-cache"]) == 0
    for a, b in zip(_ids(out), _ids(tmp_path / "plain")):
        np.testing.assert_array_equal(a, b)
    assert not (tmp_path / "plain" / ".qg-cache").exists()


def test_warm_job_reuses_views_for_new_queries_and_other_settings(job, tmp_path, indoor_small):
    cache = tmp_path / "shared-cache"
    assert main(job + ["--out", str(tmp_path / "a"), "--cache", str(cache)]) == 0
    # another query and degraded masks: the views come from the cache, the candidates are new
    q2 = tmp_path / "q2.txt"
    q2.write_text("navy vase\n")
    args = ["batch", str(indoor_small / "scene.ply"), "--queries", str(q2), "--views", "8", "--cache", str(cache),
            "--mask-dilate", "2"]
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    st = _cache_stats(tmp_path / "b")
    assert st["views_rendered"] == 0 and st["views_loaded"] >= 8 and st["candidates_computed"] == 8
    assert main(args + ["--out", str(tmp_path / "c"), "--no-cache"]) == 0
    np.testing.assert_array_equal(_ids(tmp_path / "b")[0], _ids(tmp_path / "c")[0])


def test_damaged_cache_entry_is_recomputed(job, tmp_path):
    out = tmp_path / "o"
    assert main(job + ["--out", str(out)]) == 0
    entries = sorted((out / ".qg-cache" / "candidates").iterdir())
    entries[0].write_bytes(b"not an npz")
    assert main(job + ["--out", str(out)]) == 0
    st = _cache_stats(out)
    # the damaged entry's view batch is redone (its 2 views x 2 queries); everything else is loaded
    assert 1 <= st["candidates_computed"] <= 4 and st["candidates_loaded"] >= 12
    assert main(job + ["--out", str(tmp_path / "plain"), "--no-cache"]) == 0
    for a, b in zip(_ids(out), _ids(tmp_path / "plain")):
        np.testing.assert_array_equal(a, b)


def test_totals_kept_without_the_winner_depth_are_made_again_and_give_the_same_ids(job, tmp_path):
    out = tmp_path / "o"
    assert main(job + ["--out", str(out)]) == 0
    totals = sorted((out / ".qg-cache").rglob("*.totals.npz"))
    assert len(totals) == 8
    first = {}
    for k, f in enumerate(totals):  # as an earlier version kept them: no depth, or one made by another rule
        with np.load(f) as z:
            assert z["depth"].dtype == np.float16 and z["depth"].ndim == 2
            ids, total, first[f] = z["ids"], z["total"], z["depth"]
        buf = io.BytesIO()
        np.savez(buf, ids=ids, total=total, **({"depth": np.zeros_like(first[f]), "depth_rule": np.int64(1)}
                                              if k % 2 else {}))
        f.write_bytes(buf.getvalue())
    assert main(job + ["--out", str(out)]) == 0
    st = _cache_stats(out)
    # the views are read to make the depth again; the candidates stay (nothing is segmented again)
    assert st["views_rendered"] == 0 and st["views_loaded"] == 8
    assert st["candidates_computed"] == 0 and st["candidates_loaded"] == 16
    for f in totals:
        with np.load(f) as z:
            np.testing.assert_array_equal(z["depth"], first[f])  # made again, the same
    assert main(job + ["--out", str(tmp_path / "plain"), "--no-cache"]) == 0
    for a, b in zip(_ids(out), _ids(tmp_path / "plain")):
        np.testing.assert_array_equal(a, b)


def test_view_batch_must_be_positive(job, tmp_path, capsys):
    assert main(job + ["--out", str(tmp_path / "o"), "--view-batch", "0"]) == 2
    assert "--view-batch" in capsys.readouterr().err


def _poll_kill(proc, folder, n_files, timeout=120.0):
    """SIGKILL ``proc`` (the driver) once ``folder`` holds >= n_files entries; True if killed mid-job."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if proc.poll() is not None:
            return False
        if folder.is_dir() and len([p for p in folder.iterdir() if p.suffix == ".npz"]) >= n_files:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    raise AssertionError("the driver never wrote candidates")


@pytest.mark.slow
def test_killed_driver_resumes_on_ray(indoor_small, tmp_path):
    """A real Ray cluster (ray.cluster_utils.Cluster, two nodes); the driver is a separate `qg batch`
    process, SIGKILLed after its first view batch persisted; the re-run resumes and matches a clean run."""
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    from qg_dist.store.writer import import_scene

    store = tmp_path / "s.zarr"
    import_scene(indoor_small / "scene.ply", str(store), max_per_tile=4000, labels=str(indoor_small / "labels.npy"))
    q = tmp_path / "q.txt"
    q.write_text(QUERIES)
    out = tmp_path / "o"
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 2, "include_dashboard": False})
    cluster.add_node(num_cpus=2)
    cluster.wait_for_nodes()
    try:
        args = ["batch", str(store), "--queries", str(q), "--cameras", str(indoor_small / "cameras.json"),
                "--instances", str(indoor_small / "instances.json"), "--views", "12", "--view-batch", "1",
                "--executor", "ray", "--address", cluster.address]
        cmd = [sys.executable, "-m", "qg_dist.cli.main", *args, "--out", str(out)]
        proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        assert _poll_kill(proc, out / ".qg-cache" / "candidates", 2), "the job ended before it could be killed"
        assert not (out / "instances.parquet").exists()
        done = len(list((out / ".qg-cache" / "candidates").glob("*.npz")))
        assert 2 <= done < 24
        rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert rerun.returncode == 0, rerun.stderr[-2000:]
        st = _cache_stats(out)
        assert st["candidates_loaded"] >= done - 1 and st["candidates_computed"] <= 24 - (done - 1)
        assert st["views_rendered"] < 12
        clean = tmp_path / "clean"
        rc = subprocess.run([sys.executable, "-m", "qg_dist.cli.main", *args, "--out", str(clean), "--no-cache"],
                            capture_output=True, text=True, timeout=600)
        assert rc.returncode == 0, rc.stderr[-2000:]
        a, b = _ids(out), _ids(clean)
        assert len(a) == len(b) == 2
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    finally:
        if ray.is_initialized():
            ray.shutdown()
        cluster.shutdown()
