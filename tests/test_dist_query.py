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

    from qg_dist.query.session import RAY_REDUCE_MIN_QUERIES

    texts = [i["text"] for i in json.loads((indoor_small / "instances.json").read_text())["instances"]]
    texts = list(dict.fromkeys(["navy vase", "silver bowl"] + texts))[:RAY_REDUCE_MIN_QUERIES]  # reducers on Ray
    q = tmp_path / "q.txt"
    q.write_text("\n".join(texts) + "\n")
    common = ["batch", str(store), "--queries", str(q), "--cameras", str(indoor_small / "cameras.json"),
              "--instances", str(indoor_small / "instances.json"), "--views", "8"]
    assert main(common + ["--out", str(tmp_path / "local")]) == 0
    assert main(common + ["--out", str(tmp_path / "ray"), "--executor", "ray"]) == 0
    a = pq.read_table(tmp_path / "local" / "instances.parquet").to_pylist()
    b = pq.read_table(tmp_path / "ray" / "instances.parquet").to_pylist()
    assert [r["query"] for r in a] == [r["query"] for r in b] and len(a) >= 2
    assert "reducer_peak_private_mib" in json.loads((tmp_path / "ray" / "run.json").read_text())["ray"]
    for ra, rb in zip(a, b):
        np.testing.assert_array_equal(ra["gaussian_ids"], rb["gaussian_ids"])


def test_ray_executor_needs_a_store(indoor_small, tmp_path, capsys):
    from qg_dist.cli.main import main

    rc = main(["query", str(indoor_small / "scene.ply"), "navy vase", "--executor", "ray", "--out", str(tmp_path / "o")])
    assert rc == 2 and "tile store" in capsys.readouterr().err


def test_label_channels_in_the_render_pass_give_the_separate_label_render_masks(indoor_small, tmp_path):
    """The annotations masks a batch gets from the image pass (LabelSets carried by render_views) are the
    masks of a separate label render."""
    from qg_dist.cameras.inria_json import read_cameras_json
    from qg_dist.query.views import render_views
    from qg_dist.scene.labels import read_instances
    from qg_dist.segment.annotations import StoreAnnotationSegmenter
    from qg_dist.segment.base import SegView
    from qg_dist.store.reader import open_store
    from qg_dist.store.writer import import_scene

    url = str(tmp_path / "s.zarr")
    import_scene(str(indoor_small / "scene.ply"), url, max_per_tile=4000, labels=str(indoor_small / "labels.npy"))
    store = open_store(url)
    cams = read_cameras_json(indoor_small / "cameras.json")
    _, inst = read_instances(indoor_small / "instances.json")
    texts = ["navy vase", "silver bowl", inst[0].category]
    fused, plain = StoreAnnotationSegmenter(store, inst), StoreAnnotationSegmenter(store, inst)
    spec = fused.label_sets(texts)
    assert spec is not None and len(spec.sets) == 3
    views = render_views(store, cams, [1, 2, 3], progress=False, features=fused.render_features(spec))
    for v in views:
        assert v.feature.shape == (v.camera.height, v.camera.width, 3)
        fused.accept(v.name, v.feature, v.alpha, spec)
    sv = [SegView(v.name, v.rgb, v.camera, v.index) for v in views]
    plain.prepare(sv, texts)
    n_masked = 0
    for t in texts:
        for a, b in zip(fused.segment(sv, t), plain.segment(sv, t)):
            np.testing.assert_array_equal(a.mask, b.mask)
            n_masked += int(a.mask.any())
    assert n_masked >= 4
