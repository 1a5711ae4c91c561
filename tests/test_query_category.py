"""A category query's instances (``reduce_query(..., multi=True)``): each instance's chain of stages as one
job on the threads equals the reference, each stage over all instances."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def captured(city_small, tmp_path_factory):
    """The per-view candidates of three category queries on the small city, as `qg query --multi` reduces
    them (captured at the reducer)."""
    import qg_dist.executors.local as local
    from qg_dist.cli.main import main

    got = []
    real = local.reduce_query

    def capture(positions, text, cands, cfg, **kw):
        got.append((positions, text, cands, cfg))
        return real(positions, text, cands, cfg, **kw)

    out = tmp_path_factory.mktemp("category")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(local, "reduce_query", capture)
        for cat in ("building", "tree", "car"):
            assert main(["query", str(city_small / "scene.ply"), cat, "--views", "8",
                         "--cameras", str(city_small / "cameras.json"),
                         "--instances", str(city_small / "instances.json"), "--multi",
                         "--out", str(out / cat)]) == 0
    assert len(got) == 3
    return got


def _same(a, b):
    assert [len(i.ids) for i in a.instances] == [len(i.ids) for i in b.instances]
    for x, y in zip(a.instances, b.instances):
        np.testing.assert_array_equal(x.ids, y.ids)
        assert x.score == y.score and x.rank == y.rank
    assert a.stage_ids.keys() == b.stage_ids.keys()
    for k in a.stage_ids:
        np.testing.assert_array_equal(a.stage_ids[k], b.stage_ids[k])


def test_category_chains_equal_the_stage_by_stage_reference(captured):
    from qg_dist.query.pipeline import reduce_query

    total = 0
    for positions, text, cands, cfg in captured:
        ref = reduce_query(positions, text, cands, cfg, multi=True, category="stages")
        got = reduce_query(positions, text, cands, cfg, multi=True)
        _same(got, ref)
        total += len(got.instances)
        assert set(got.timings) >= {"lift", "fusion", "cluster", "consistency", "completion"}
        assert all(v >= 0 for v in got.timings.values())
    assert total >= 6  # several instances per category: the chains really ran side by side


def test_category_chains_on_one_thread_equal_those_on_two(captured):
    import qg_dist.util.threads as threads
    from qg_dist.query.pipeline import reduce_query

    positions, text, cands, cfg = captured[0]
    two = reduce_query(positions, text, cands, cfg, multi=True)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(threads, "workers", lambda: 1)
        one = reduce_query(positions, text, cands, cfg, multi=True)
    _same(one, two)
    with pytest.raises(ValueError, match="category"):
        reduce_query(positions, text, cands, cfg, multi=True, category="nope")
