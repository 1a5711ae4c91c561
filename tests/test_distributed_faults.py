"""Faults on a simulated multi-node cluster (ray.cluster_utils.Cluster): a worker node removed between two
batches of one render job; the tile actors it held restart elsewhere and the views are unchanged."""

from __future__ import annotations

import numpy as np
import pytest

ray = pytest.importorskip("ray")
from ray.cluster_utils import Cluster  # noqa: E402

from qg_dist.cameras.inria_json import read_cameras_json  # noqa: E402
from qg_dist.config import Config, apply_overrides  # noqa: E402
from qg_dist.distributed.executor import RayExecutor  # noqa: E402
from qg_dist.sortlast.render import render_store  # noqa: E402
from qg_dist.sources import StoreSource  # noqa: E402
from qg_dist.store.reader import open_store  # noqa: E402


@pytest.mark.slow
def test_worker_node_removed_mid_job(indoor_small, tmp_path):
    from qg_dist.store.writer import import_scene

    url = str(tmp_path / "s.zarr")
    import_scene(indoor_small / "scene.ply", url, max_per_tile=4000)
    store = open_store(url)
    cams = read_cameras_json(indoor_small / "cameras.json")
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    worker = cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    ray.init(address=cluster.address, log_to_driver=False)
    try:
        cfg = apply_overrides(Config(), {"ray": {"num_cpus": 0.25, "compositor_cpus": 0.25}}, "test")
        with RayExecutor(StoreSource.open(url), cfg, n_actors=2) as ex:
            first = ex.render_views(cams, [1])
            nodes = {i["node"] for i in ex.actor_info()}
            assert worker.node_id in nodes and len(nodes) == 2  # SPREAD: one actor per node
            cluster.remove_node(worker)
            second = ex.render_views(cams, [1, 6])  # the lost actor restarts on the head node
            assert {i["node"] for i in ex.actor_info()} == nodes - {worker.node_id}
        for v in first + second:
            np.testing.assert_array_equal(v.max_id, render_store(store, cams[v.index]).max_id)
        np.testing.assert_array_equal(first[0].rgb, second[0].rgb)
    finally:
        ray.shutdown()
        cluster.shutdown()
