"""One contract for every executor (local on a scene, local on a store, Ray tile actors on a store): the same
views, the same channel masks, the same instances."""

from __future__ import annotations

import numpy as np
import pytest

from qg_dist.cameras.inria_json import read_cameras_json
from qg_dist.config import Config, apply_overrides
from qg_dist.render.channels import LabelSets
from qg_dist.scene.labels import read_instances
from qg_dist.sources import open_source

# several actors and compositors on 2 CPUs; every batch on Ray reduces on reducer tasks
CFG = apply_overrides(Config(), {"ray": {"num_cpus": 0.25, "compositor_cpus": 0.25, "reduce_min_queries": 2,
                                         "actors": 2},
                                 "run": {"view_batch": 3}, "query": {"views": 6}}, "test")
KINDS = ["local-scene", "local-store", "ray-store"]


@pytest.fixture(scope="module")
def store_path(indoor_small, tmp_path_factory):
    from qg_dist.store.writer import import_scene

    out = tmp_path_factory.mktemp("ex") / "indoor.zarr"
    import_scene(indoor_small / "scene.ply", out, max_per_tile=3000, labels=indoor_small / "labels.npy")
    return out


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)  # never a running cluster
    yield
    ray.shutdown()


def _executor(kind, indoor_small, store_path, request):
    from qg_dist.executors import executor_class

    name, where = kind.split("-")
    if name == "ray":
        request.getfixturevalue("ray_cluster")
    source = open_source(indoor_small / "scene.ply" if where == "scene" else store_path).labelled(None)
    return source, executor_class(name)(source, CFG)


@pytest.fixture(scope="module", params=KINDS)
def executor(request, indoor_small, store_path):
    source, ex = _executor(request.param, indoor_small, store_path, request)
    with ex:
        yield request.param, source, ex


@pytest.fixture(scope="module")
def reference(indoor_small, store_path, request):
    """What the local executor on the scene file gives: views with the label channels of three sets."""
    source, ex = _executor("local-scene", indoor_small, store_path, request)
    cams = read_cameras_json(indoor_small / "cameras.json")
    spec = LabelSets(((0,), (1, 2), (3,)))
    return cams, spec, ex.render_views(cams, [1, 4, 9, 12], channels=spec)


def test_views_come_back_in_order_and_equal(executor, reference):
    kind, _, ex = executor
    cams, spec, ref = reference
    got = ex.render_views(cams, [v.index for v in ref], channels=spec)
    assert [v.index for v in got] == [v.index for v in ref] and ex.name == kind.split("-")[0]
    for a, b in zip(got, ref):
        assert a.camera == b.camera and a.rgb.shape == b.rgb.shape
        assert np.mean(a.max_id == b.max_id) >= 0.995  # sort-last equals the single pass up to wall ties
        assert np.mean(np.abs(a.rgb - b.rgb).max(axis=-1) > 1e-3) <= 0.01  # the 1e-4 stop, rounding
        assert a.channel_masks.shape == (spec.n,) + b.max_id.shape
        assert np.mean(a.channel_masks == b.channel_masks) >= 0.995
    assert sum(int(v.channel_masks.sum()) for v in ref) > 100


def test_channels_only_pass_gives_the_render_pass_masks(executor, reference):
    _, _, ex = executor
    cams, spec, ref = reference
    carried = ex.render_views(cams, [ref[0].index, ref[2].index], channels=spec)
    alone = ex.render_masks(cams, [ref[0].index, ref[2].index], spec)
    for v, m in zip(carried, alone):
        np.testing.assert_array_equal(v.channel_masks, m)
    plain = ex.render_views(cams, [ref[1].index])[0]
    assert plain.channel_masks is None


def test_same_instances_from_every_executor(indoor_small, store_path, request, tmp_path):
    from qg_dist.run.session import QuerySession
    from qg_dist.segment.annotations import AnnotationSegmenter, source_masks

    cams = read_cameras_json(indoor_small / "cameras.json")
    _, inst = read_instances(indoor_small / "instances.json")
    texts = ["navy vase", "silver bowl", inst[0].category]
    got = {}
    for kind in KINDS:
        source, ex = _executor(kind, indoor_small, store_path, request)
        seg = AnnotationSegmenter(inst, render_masks=source_masks(source))
        with QuerySession(source, cams, CFG, seg, executor=ex) as s:
            results, rows = s.run_batch(texts, tmp_path / kind, progress=False)
        got[kind] = [r.instances[0].ids if r.instances else None for r in results]
        assert (tmp_path / kind / "instances.parquet").is_file() and (tmp_path / kind / "run.json").is_file()
    assert all(g is not None for g in got["local-scene"])
    for kind in KINDS[1:]:
        for a, b in zip(got["local-scene"], got[kind]):
            np.testing.assert_array_equal(a, b)


def test_recorded_drawn_blocks_give_the_same_masks(executor, reference):
    """A store's render records where each tile drew; a channels-only pass given that record reads only
    the tiles that drew inside each label window, and its masks are the render pass's."""
    kind, _, ex = executor
    cams, spec, ref = reference
    idx = [v.index for v in ref]
    carried = ex.render_views(cams, idx, channels=spec)
    drawn = [v.drawn for v in carried]
    if kind.endswith("scene"):
        assert all(d is None for d in drawn)
        return
    for d, cam in zip(drawn, (cams[i] for i in idx)):
        assert d is not None and len(d.tiles) and len(set(d.tiles.tolist())) == len(d.tiles)
        assert d.grid == (-(-cam.height // 16), -(-cam.width // 16)) and d.blocks().any()
    for c in spec.chunks(1):
        k = spec.sets.index(c.sets[0])
        for v, m in zip(carried, ex.render_masks(cams, idx, c, drawn=drawn)):
            np.testing.assert_array_equal(v.channel_masks[k], m[0])
