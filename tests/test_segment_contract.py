"""One contract for every segmenter: annotations, masks and grounded-sam run through the same tests."""

from __future__ import annotations

import numpy as np
import pytest

from qg_dist.cameras.inria_json import read_cameras_json
from qg_dist.scene.io import load_scene
from qg_dist.scene.labels import read_instances, read_labels
from qg_dist.segment.base import SegView
from qg_dist.util.images import save_png
from qg_dist.util.slug import slugify

QUERY = "navy vase"


@pytest.fixture(scope="module")
def views(indoor_small):
    from qg_dist.render.api import render

    scene = load_scene(indoor_small / "scene.ply")
    cams = read_cameras_json(indoor_small / "cameras.json")[1:5]
    return [SegView(c.name, render(scene, c).rgb, c, i + 1) for i, c in enumerate(cams)]


def _labelled_source(indoor_small):
    from qg_dist.sources import MemorySource

    scene = load_scene(indoor_small / "scene.ply")
    return MemorySource(scene, indoor_small / "scene.ply", labels=read_labels(indoor_small / "labels.npy", len(scene)))


def _annotations(indoor_small, tmp_path_factory, views):
    from qg_dist.segment.annotations import AnnotationSegmenter, source_masks

    _, inst = read_instances(indoor_small / "instances.json")
    return AnnotationSegmenter(inst, render_masks=source_masks(_labelled_source(indoor_small))), True


def _masks(indoor_small, tmp_path_factory, views):
    from qg_dist.segment.masks import MaskFolderSegmenter

    ann, _ = _annotations(indoor_small, tmp_path_factory, views)
    root = tmp_path_factory.mktemp("masks")
    for v, r in zip(views, ann.segment(views, QUERY)):
        save_png(root / slugify(QUERY) / f"{v.name}.png", r.mask)
    for v in views:  # the "nothing here" query: empty masks
        save_png(root / slugify("purple elephant") / f"{v.name}.png", np.zeros((v.camera.height, v.camera.width), bool))
    return MaskFolderSegmenter(root), True


def _grounded_sam(indoor_small, tmp_path_factory, views):
    pytest.importorskip("transformers")
    from tiny_models import build_tiny_models

    from qg_dist.segment.grounded_sam import GroundedSamSegmenter

    models = build_tiny_models(tmp_path_factory.mktemp("models"))
    return GroundedSamSegmenter(models, box_threshold=0.0, text_threshold=0.0, batch_size=2), False


@pytest.fixture(scope="module", params=[_annotations, _masks, _grounded_sam], ids=["annotations", "masks", "grounded-sam"])
def segmenter(request, indoor_small, tmp_path_factory, views):
    return request.param(indoor_small, tmp_path_factory, views)


def test_one_bool_mask_per_view_at_view_resolution(segmenter, views):
    seg, _ = segmenter
    out = seg.segment(views, QUERY)
    assert len(out) == len(views) and isinstance(seg.name, str)
    for v, r in zip(views, out):
        assert r.mask.dtype == bool and r.mask.shape == (v.camera.height, v.camera.width)
        assert r.score is None or 0.0 <= r.score <= 1.0


def test_batching_and_repeats_do_not_change_masks(segmenter, views):
    seg, _ = segmenter
    together = [r.mask for r in seg.segment(views, QUERY)]
    alone = [seg.segment([v], QUERY)[0].mask for v in views]
    again = [r.mask for r in seg.segment(views, QUERY)]
    for a, b, c in zip(together, alone, again):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)


def test_ground_truth_segmenters_find_the_object_and_nothing_for_nonsense(segmenter, views):
    seg, knows_truth = segmenter
    if not knows_truth:
        pytest.skip("random-weight model: its masks carry no meaning (its own tests check thresholds)")
    found = [r.mask for r in seg.segment(views, QUERY)]
    assert sum(m.sum() for m in found) > 50
    empty = seg.segment(views, "purple elephant")
    assert all(not r.mask.any() for r in empty) and all(r.score in (None, 0.0) for r in empty)


def test_annotation_masks_carried_by_the_render_pass_equal_the_separate_label_render(indoor_small, views,
                                                                                      monkeypatch):
    """The ChannelSegmenter path: the label channels of a batch blended in the image render (and a pass of
    more channels than one render carries, split in chunks) give the masks of a label render per set."""
    import qg_dist.executors.local as local
    from qg_dist.config import Config
    from qg_dist.segment.annotations import AnnotationSegmenter
    from qg_dist.segment.base import ChannelSegmenter, channels_of

    _, inst = read_instances(indoor_small / "instances.json")
    ann, _ = _annotations(indoor_small, None, views)
    texts = [QUERY, "vase", "purple elephant"] + [i.text for i in inst]
    direct = {t: [r.mask for r in ann.segment(views, t)] for t in texts}
    carried = AnnotationSegmenter(inst)  # no renderer of its own: every mask must come from the pass
    assert isinstance(carried, ChannelSegmenter)
    spec = channels_of(carried, texts)
    assert spec.n == len({tuple(sorted(s)) for s in spec.sets}) >= 3
    monkeypatch.setattr(local, "CHANNELS_PER_PASS", 2)  # several passes for one spec
    ex = local.LocalExecutor(_labelled_source(indoor_small), Config())
    cams = [v.camera for v in views]
    for v in ex.render_views(cams, list(range(len(cams))), channels=spec):
        assert v.channel_masks.shape == (spec.n, v.camera.height, v.camera.width)
        carried.accept(v.name, spec, v.channel_masks)
        assert carried.missing(v.name, spec) is None
    for t in texts:
        for a, b in zip(direct[t], [r.mask for r in carried.segment(views, t)]):
            np.testing.assert_array_equal(a, b)


def test_annotation_matching_rules(indoor_small):
    from qg_dist.segment.annotations import match_instances

    _, inst = read_instances(indoor_small / "instances.json")
    vase = [i.id for i in inst if i.text == "navy vase"]
    assert match_instances(inst, "  Navy   VASE ") == vase
    cat = inst[0].category
    assert match_instances(inst, cat.upper()) == [i.id for i in inst if i.category == cat]
    assert match_instances(inst, "purple elephant") == []
