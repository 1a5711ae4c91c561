"""The import's Ray executor on a real local Ray: one task per part, the same store as the local executor."""

from __future__ import annotations

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from qg_dist.store.executors import RayTasks  # noqa: E402
from qg_dist.store.reader import open_store  # noqa: E402
from qg_dist.store.writer import import_scene  # noqa: E402

from test_store_import import check_invariants  # noqa: E402 (same folder)
from test_store_io import random_scene  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)  # never a running cluster
    yield
    ray.shutdown()


def _arrays(path):
    import zarr

    def walk(g, prefix=""):
        for k, v in g.members():
            if isinstance(v, zarr.Array):
                yield prefix + k, v[...]
            else:
                yield from walk(v, prefix + k + "/")

    return dict(walk(zarr.open_group(str(path), mode="r")))


def test_ray_tasks_write_the_same_store_as_the_local_executor(cluster, tmp_path):
    scene = random_scene(7, 5000, sh_degree=1)
    labels = np.random.default_rng(8).integers(-1, 5, 5000).astype(np.int32)
    opts = dict(max_per_tile=250, labels=labels, part_rows=600, block_size=1200)
    a = import_scene(scene, tmp_path / "local.zarr", **opts)
    b = import_scene(scene, tmp_path / "ray.zarr", executor=RayTasks(), **opts)
    assert b.n_parts == a.n_parts >= 4 and b.n_tiles == a.n_tiles
    la, lb = _arrays(tmp_path / "local.zarr"), _arrays(tmp_path / "ray.zarr")
    assert la.keys() == lb.keys()
    for k in la:
        np.testing.assert_array_equal(la[k], lb[k], err_msg=k)
    check_invariants(open_store(tmp_path / "ray.zarr"), scene, labels)


def test_cli_tile_with_the_ray_executor(cluster, tmp_path, capsys):
    from qg_dist.cli.main import main
    from qg_dist.scene.ply_write import write_ply

    write_ply(tmp_path / "s.ply", random_scene(9, 4000, sh_degree=0))
    assert main(["tile", str(tmp_path / "s.ply"), "--out", str(tmp_path / "s.zarr"), "--max-per-tile", "300",
                 "--part-rows", "500", "--executor", "ray"]) == 0
    out = capsys.readouterr().out
    assert "tiled 4,000 Gaussians" in out and "parts on ray" in out
    st = open_store(tmp_path / "s.zarr")
    assert st.attrs["n_parts"] >= 4 and st.index.count.max() <= 300
