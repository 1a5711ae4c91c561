"""The warm path of a resident session (qg serve): O(mask) candidates equal ViewCandidates.of_view, a warm
text query renders nothing and gives the batch job's ids, the resident lifter's SegViews are lazy."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from qg_dist.cameras.model import Camera
from qg_dist.query.candidates import ViewCandidates, ViewTotals
from qg_dist.query.views import RenderedView
from qg_dist.run.fastlift import candidates_of_mask


def _view(rng, h=37, w=53, n_ids=400):
    cam = Camera.look_at("v", [0, -5, 1], [0, 0, 0], width=w, height=h)
    max_id = rng.integers(-1, n_ids, size=(h, w))
    max_id[rng.random((h, w)) < 0.2] = -1
    return RenderedView(3, cam, np.zeros((h, w, 3), np.float32), max_id.astype(np.int64), np.ones((h, w), np.float32))


def _assert_same(a: ViewCandidates, b: ViewCandidates):
    for f in dataclasses.fields(ViewCandidates):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            x = np.zeros(0, np.int64) if x is None else x
            y = np.zeros(0, np.int64) if y is None else y
            assert x.dtype == y.dtype and np.array_equal(x, y), f.name
        elif isinstance(x, ViewTotals):
            assert np.array_equal(x.ids, y.ids) and np.array_equal(x.total, y.total)
        else:
            assert x == y, f.name


@pytest.mark.parametrize("seed", range(12))
def test_candidates_of_mask_equal_of_view(seed):
    rng = np.random.default_rng(seed)
    v = _view(rng)
    totals = ViewTotals.of_view(v)
    h, w = v.max_id.shape
    for band in (0, 1, 2, 3, 6):
        masks = [np.zeros((h, w), bool), rng.random((h, w)) < 0.05]
        m = np.zeros((h, w), bool)  # a blob on the frame's edge, one in the middle, a single pixel
        m[: rng.integers(2, 12), rng.integers(0, 20):rng.integers(25, w)] = True
        m[20:30, 10:16] = True
        m[h - 1, w - 1] = True
        masks += [m, ~m, np.ones((h, w), bool)]
        for mask in masks:
            fast, ref = candidates_of_mask(v, mask, totals, band=band), ViewCandidates.of_view(v, mask, totals, band=band)
            _assert_same(fast, ref)
            # the consistency stage's mask: from the box the fast path kept, = the full-frame band of the reference
            got, want = fast.view_mask(), ref.view_mask()
            assert np.array_equal(got.grown, want.grown) and got.against == want.against
            assert np.array_equal(got.inside, want.inside) and np.array_equal(got.visible, want.visible)


def test_candidates_of_mask_refuses_a_wrong_shape():
    v = _view(np.random.default_rng(0))
    with pytest.raises(ValueError, match="shape"):
        candidates_of_mask(v, np.zeros((3, 3), bool))


def test_resident_session_answers_warm_queries_like_a_batch_job(indoor_small, tmp_path):
    """Warm: every view rendered once (with the vocabulary's channels); a text query then renders nothing,
    and its ids equal a batch job's on the same views."""
    from qg_dist.cli.main import build_parser, main
    from qg_dist.cli.query import open_session
    import pyarrow.parquet as pq

    def args(out, *extra):
        return build_parser().parse_args(["query", str(indoor_small / "scene.ply"), "x", "--views", "4",
                                          "--out", str(out), "--no-cache", *extra])

    with open_session(args(tmp_path / "r"), resident=True) as s:
        s.warm(progress=False)
        renders = s.executor.views_rendered
        assert renders == len(s.view_indices())
        got = {t: s.query(t) for t in ("navy vase", "silver bowl", "vase", "no such thing")}
        assert s.executor.views_rendered == renders  # warm: no render, no channels-only pass
        lazy = [sv for sv in s.lifter._segviews.values()]
        assert lazy and all(sv._image is None for sv in lazy)  # annotations never looked at an image
        idx = s.view_indices()
        assert s.lifter.load(["vase"], s.cams, idx, {}) == []  # kept: nothing to make again
        s.lifter.forget()
        assert s.lifter.load(["vase"], s.cams, idx, {}) == idx  # forgotten: a new query makes them afresh
        again = s.query("vase")
        assert [i.ids.tolist() for i in again.instances] == [i.ids.tolist() for i in got["vase"].instances]
    q = tmp_path / "q.txt"
    q.write_text("navy vase\nsilver bowl\nvase\n")
    assert main(["batch", str(indoor_small / "scene.ply"), "--queries", str(q), "--views", "4", "--no-cache",
                 "--out", str(tmp_path / "b")]) == 0
    rows = pq.read_table(tmp_path / "b" / "instances.parquet").to_pylist()
    for r in rows:
        inst = got[r["query"]].instances[r["rank"]]
        assert np.array_equal(inst.ids, np.asarray(r["gaussian_ids"])), r["query"]
    assert not got["no such thing"].instances


def test_lift_on_threads_equals_the_serial_lift(indoor_small, tmp_path, monkeypatch):
    """Large masks are lifted on threads (run/lift.py, THREADED_LIFT_PIXELS): the same candidates, the same
    answers as view by view."""
    from qg_dist.cli.main import build_parser
    from qg_dist.cli.query import open_session
    from qg_dist.run import lift as lift_mod

    args = build_parser().parse_args(["query", str(indoor_small / "scene.ply"), "x", "--views", "6",
                                      "--out", str(tmp_path / "r"), "--no-cache"])
    texts = ["navy vase", "vase", "silver bowl"]
    got = {}
    for mode, threshold in (("threads", 0), ("serial", 1 << 62)):
        monkeypatch.setattr(lift_mod, "THREADED_LIFT_PIXELS", threshold)
        with open_session(args, resident=True) as s:
            cands, _ = s.candidates(texts, progress=False)
            got[mode] = (cands, {t: [i.ids.tolist() for i in s.query(t, multi=True).instances] for t in texts})
    (ct, qt), (cs, qs) = got["threads"], got["serial"]
    assert qt == qs and any(qt.values())
    assert ct.keys() == cs.keys()
    for k in ct:
        for f in ("in_ids", "in_count", "near_ids", "near_count", "mask_bits"):
            np.testing.assert_array_equal(getattr(ct[k], f), getattr(cs[k], f))
        assert ct[k].against == cs[k].against
