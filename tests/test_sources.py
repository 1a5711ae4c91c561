"""One contract for every scene source (a scene file in memory, a tile store): the same Gaussians, the same
renders and channels, the same subsets and labels, whichever kind a command holds (the way zarr-python
runs every store through ``StoreTests``)."""

from __future__ import annotations

import numpy as np
import pytest

from qg_dist.cameras.inria_json import read_cameras_json
from qg_dist.errors import QGInputError
from qg_dist.render.channels import IdSets, LabelSets, coverage_masks
from qg_dist.scene.io import load_scene
from qg_dist.scene.labels import read_labels
from qg_dist.sources import MemorySource, StoreSource, open_source


@pytest.fixture(scope="module")
def store_path(indoor_small, tmp_path_factory):
    from qg_dist.store.writer import import_scene

    out = tmp_path_factory.mktemp("src") / "indoor.zarr"
    import_scene(indoor_small / "scene.ply", out, max_per_tile=3000, labels=indoor_small / "labels.npy")
    return out


@pytest.fixture(scope="module", params=["scene", "store"])
def source(request, indoor_small, store_path):
    path = indoor_small / "scene.ply" if request.param == "scene" else store_path
    return open_source(path, cache_bytes=64 << 20)


@pytest.fixture(scope="module")
def truth(indoor_small):
    scene = load_scene(indoor_small / "scene.ply")
    return scene, read_labels(indoor_small / "labels.npy", len(scene)), read_cameras_json(indoor_small / "cameras.json")


def test_open_source_picks_the_kind(source, indoor_small, store_path):
    assert isinstance(source, MemorySource if source.kind == "scene" else StoreSource)
    assert source.location in (str(indoor_small / "scene.ply"), str(store_path))


def test_same_gaussians_in_vertex_order(source, truth):
    scene, _, _ = truth
    assert len(source) == len(scene)
    ids = np.random.default_rng(0).permutation(len(scene))[:500]
    np.testing.assert_array_equal(source.positions.take(ids), scene.positions[ids])
    lo, hi = np.quantile(scene.positions, 0.3, axis=0), np.quantile(scene.positions, 0.6, axis=0)
    inside = np.flatnonzero(np.all((scene.positions >= lo) & (scene.positions <= hi), axis=1))
    got, pos = source.positions.in_box_positions(lo, hi)
    np.testing.assert_array_equal(got, inside)
    np.testing.assert_array_equal(pos, scene.positions[inside])
    assert 0 < len(source.positions.sample(1000)) <= 2000
    sub = source.subset(ids[::-1])
    for name in ("positions", "scales", "quats", "opacity", "sh"):
        np.testing.assert_array_equal(getattr(sub, name), getattr(scene.subset(ids[::-1]), name))


def test_render_equals_the_single_pass_and_carries_channels(source, truth):
    from qg_dist.render.api import render

    scene, labels, cams = truth
    cam = cams[5]
    ref = render(scene, cam)
    r = source.render(cam)
    assert r.rgb.shape == (cam.height, cam.width, 3) and r.max_id.dtype == np.int64
    assert np.mean(r.max_id == ref.max_id) >= 0.995  # sort-last: exact up to ties at cell walls
    assert np.mean(np.abs(r.rgb - ref.rgb).max(axis=-1) > 1e-3) <= 0.01  # the 1e-4 stop, rounding
    seen = labels[ref.max_id[ref.max_id >= 0]]
    top = np.bincount(seen[seen >= 0]).argmax()  # the instance winning most pixels of this view
    member = np.flatnonzero(labels == top)
    by_label = source.labelled(None).render(cam, channels=LabelSets(((int(top),),)))
    by_ids = source.render(cam, channels=IdSets((member,)))
    a = coverage_masks(by_label.feature, by_label.alpha, 1)[0]
    b = coverage_masks(by_ids.feature, by_ids.alpha, 1)[0]
    np.testing.assert_array_equal(a, b)
    assert a.sum() > 20
    mono = render(scene, cam, features=np.isin(np.arange(len(scene)), member).astype(np.float32)[:, None])
    assert np.mean(a == coverage_masks(mono.feature, mono.alpha, 1)[0]) >= 0.995


def test_labels_and_ground_truth(source, truth, indoor_small):
    _, labels, _ = truth
    src = source.labelled(None)
    sets = [(0,), (1, 2), (999,)]
    for got, s in zip(src.ground_truth(sets), sets):
        np.testing.assert_array_equal(got, np.flatnonzero(np.isin(labels, s)))


def test_labels_errors_say_what_to_do(source, indoor_small, tmp_path):
    if source.kind == "store":
        with pytest.raises(QGInputError, match="drop --labels"):
            source.labelled(str(indoor_small / "labels.npy"))
    else:
        alone = tmp_path / "alone.ply"
        alone.write_bytes((indoor_small / "scene.ply").read_bytes())
        with pytest.raises(QGInputError, match="--labels"):
            open_source(alone).labelled(None)


def test_identity_is_stable_and_names_the_content(source, indoor_small, store_path):
    again = open_source(indoor_small / "scene.ply" if source.kind == "scene" else store_path)
    assert again.identity() == source.identity()
    other = open_source(store_path if source.kind == "scene" else indoor_small / "scene.ply")
    assert other.identity() != source.identity()


def test_only_a_store_can_be_distributed(source, store_path):
    if source.kind == "store":
        assert source.tile_store_url() == str(store_path)
    else:
        with pytest.raises(QGInputError, match="tile store"):
            source.tile_store_url()


def test_visibility_where_the_source_gives_it(source, truth):
    scene, _, cams = truth
    vis = source.visibility(cams[:2])
    if vis is not None:
        assert vis.shape == (len(scene),) and vis.max() > 0
    assert isinstance(source.report(), dict) and source.report()["n_gaussians"] == len(scene)
