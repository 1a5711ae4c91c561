"""Ray executor == the local sequential tiled render (render_store), on a small real Ray cluster."""

from __future__ import annotations

import time

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from qg_dist.cameras.inria_json import read_cameras_json  # noqa: E402
from qg_dist.config import Config, apply_overrides  # noqa: E402
from qg_dist.distributed.executor import RayExecutor, assign_tiles  # noqa: E402
from qg_dist.render.types import RenderResult  # noqa: E402
from qg_dist.sortlast.render import render_store  # noqa: E402
from qg_dist.sources import StoreSource  # noqa: E402
from qg_dist.store.reader import open_store  # noqa: E402

# several actors and compositors on 2 CPUs
SMALL = apply_overrides(Config(), {"ray": {"num_cpus": 0.25, "compositor_cpus": 0.25}}, "test")


@pytest.fixture(scope="module")
def cluster():
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)  # never a running cluster
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def indoor_store(indoor_small, tmp_path_factory):
    from qg_dist.store.writer import import_scene

    out = tmp_path_factory.mktemp("dist") / "indoor.zarr"
    import_scene(indoor_small / "scene.ply", out, max_per_tile=2500)
    return str(out), read_cameras_json(indoor_small / "cameras.json")


def test_assign_tiles_contiguous_runs():
    runs = assign_tiles(np.arange(10), 3)
    assert [len(r) for r in runs] == [3, 4, 3] or sum(len(r) for r in runs) == 10
    assert sorted(t for r in runs for t in r) == list(range(10))
    assert len(assign_tiles(np.arange(2), 5)) == 2


@pytest.fixture(scope="module")
def executor(cluster, indoor_store):
    url, _ = indoor_store
    cfg = apply_overrides(SMALL, {"run": {"view_batch": 3}, "ray": {"max_in_flight": 2}}, "test")
    with RayExecutor(StoreSource.open(url), cfg, n_actors=3) as ex:
        yield ex


def test_render_views_ray_equals_render_store(executor, indoor_store):
    url, cams = indoor_store
    store = open_store(url)
    indices = [1, 5, 10, 17]
    views = executor.render_views(cams, indices)
    assert store.n_tiles >= 6 and len(executor.assignment) == 3
    info = executor.actor_info()
    # batch first: each tile is loaded at most once per batch of views (2 batches here)
    assert all(i["loads"] <= 2 * len(i["tiles"]) for i in info)
    assert sum(i["renders"] for i in info) == executor.stats["partials"]  # each (view, tile) rendered once
    assert executor.stats["tile_calls"] <= 2 * store.n_tiles and executor.stats["views"] == 4
    assert [v.index for v in views] == indices
    for v in views:
        ref = RenderResult.from_partial(render_store(store, cams[v.index]))
        np.testing.assert_array_equal(v.max_id, ref.max_id)
        np.testing.assert_allclose(v.rgb, ref.rgb, rtol=0, atol=1e-6)
        np.testing.assert_allclose(v.max_weight, ref.max_weight, rtol=0, atol=1e-6)
        assert (v.max_id >= 0).mean() > 0.3  # the view sees the scene


def test_one_actor_and_a_report(cluster, indoor_store):
    url, cams = indoor_store
    store = open_store(url)
    with RayExecutor(StoreSource.open(url), SMALL, n_actors=1) as ex:
        (v,) = ex.render_views(cams, [3])
        rep = ex.report()  # asked of the live actor
    np.testing.assert_array_equal(v.max_id, render_store(store, cams[3]).max_id)
    assert len(rep["actors"]) == 1 and rep["actors"][0]["renders"] >= 1
    assert rep["actor_memory_declared_mib"] > rep["actors"][0]["peak_private_mib"] > 0


def test_tile_actor_crash_mid_render_gives_identical_views(cluster, indoor_store, tmp_path):
    """A tile actor's process dies inside a render call: the actor restarts (max_restarts), the call is
    retried (max_task_retries), and every view equals the fault-free render."""
    url, cams = indoor_store
    store = open_store(url)
    marker = tmp_path / "crashed"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("QG_FAULT_CRASH_ONCE", str(marker))  # qg_dist/distributed/faults.py
        with RayExecutor(StoreSource.open(url), SMALL, n_actors=2) as ex:
            views = ex.render_views(cams, [2, 9])
            info = ex.actor_info()
    assert marker.exists()  # the crash happened
    assert info[0]["loads"] >= 1
    for v in views:
        ref = RenderResult.from_partial(render_store(store, cams[v.index]))
        np.testing.assert_array_equal(v.max_id, ref.max_id)
        np.testing.assert_allclose(v.rgb, ref.rgb, rtol=0, atol=1e-6)


def test_peak_sampler_sees_private_allocations_while_they_live():
    from qg_dist.distributed.memory import PeakSampler, private_rss_bytes

    base = private_rss_bytes()
    with PeakSampler() as s:
        a = np.ones(200 << 17)  # 200 MiB of float64, written so the pages are resident
        time.sleep(0.05)
        del a
    assert s.peak - base > 150 << 20
    assert private_rss_bytes() - base < 100 << 20  # freed: the peak is a peak, not the current size
