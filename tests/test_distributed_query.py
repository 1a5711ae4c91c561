"""--executor local and --executor ray give the same instance ids on the same store (real local Ray)."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def ray_local():
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)  # never a running cluster
    yield
    ray.shutdown()


def test_local_and_ray_executors_agree(ray_local, indoor_small, tmp_path):
    from qg_dist.cli.main import main
    from qg_dist.store.writer import import_scene

    store = tmp_path / "indoor.zarr"
    import_scene(str(indoor_small / "scene.ply"), str(store), max_per_tile=4000, labels=str(indoor_small / "labels.npy"))
    import json

    from qg_dist.config import RayConfig

    texts = [i["text"] for i in json.loads((indoor_small / "instances.json").read_text())["instances"]]
    texts = list(dict.fromkeys(["navy vase", "silver bowl"] + texts))[:RayConfig().reduce_min_queries]  # on Ray
    q = tmp_path / "q.txt"
    q.write_text("\n".join(texts) + "\n")
    common = ["batch", str(store), "--queries", str(q), "--cameras", str(indoor_small / "cameras.json"),
              "--instances", str(indoor_small / "instances.json"), "--views", "8"]
    assert main(common + ["--out", str(tmp_path / "local")]) == 0
    assert main(common + ["--out", str(tmp_path / "ray"), "--executor", "ray"]) == 0
    a = pq.read_table(tmp_path / "local" / "instances.parquet").to_pylist()
    b = pq.read_table(tmp_path / "ray" / "instances.parquet").to_pylist()
    assert [r["query"] for r in a] == [r["query"] for r in b] and len(a) >= 2
    assert "reducer_peak_private_mib" in json.loads((tmp_path / "ray" / "run.json").read_text())["executor"]
    for ra, rb in zip(a, b):
        np.testing.assert_array_equal(ra["gaussian_ids"], rb["gaussian_ids"])


def test_ray_executor_needs_a_store(indoor_small, tmp_path, capsys):
    from qg_dist.cli.main import main

    rc = main(["query", str(indoor_small / "scene.ply"), "navy vase", "--executor", "ray", "--out", str(tmp_path / "o")])
    assert rc == 2 and "tile store" in capsys.readouterr().err
