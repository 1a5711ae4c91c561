"""qg synth camera planning: every instance is clearly visible in >= 1 held-out view (index % 8 == 0) and
>= 3 query views, and each such held-out view is a small perturbation of a query view that sees it too."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qg_dist.cameras.inria_json import read_cameras_json
from qg_dist.synth.camera_plan import interleave_order, scenery
from qg_dist.synth.build import make_plan, synth_scene
from qg_dist.synth.visibility import visibility_matrix

STEP = {"city": 2.0, "indoor": 0.5, "street": 1.5}  # metres: a held-out view's distance to its nearest query view
TURN = 6.0  # degrees


def _angle(a, b) -> float:
    c = float(np.asarray(a.R)[2] @ np.asarray(b.R)[2])
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def check_coverage(plan, cams=None):
    cams = plan.cameras if cams is None else cams
    vis = visibility_matrix(cams, scenery(plan.layout))
    assert np.array_equal(vis, plan.visibility)
    C, I = vis.shape
    held = np.arange(C) % 8 == 0
    assert [c.id for c in cams] == list(range(C))
    assert len({c.name for c in cams}) == C
    assert all(cams[j].name.endswith("_heldout") == bool(held[j]) for j in range(C))
    qv, hv = vis[~held].sum(axis=0), vis[held].sum(axis=0)
    assert qv.min() >= 3, np.flatnonzero(qv < 3)
    assert hv.min() >= 1, np.flatnonzero(hv == 0)
    # close: every held-out view has query views within STEP metres and TURN degrees, and every instance
    # has a held-out view seeing it with such a neighbour that sees it too
    qi = np.flatnonzero(~held)
    qc = np.stack([cams[j].center for j in qi])
    close = np.zeros(I, bool)
    for h in np.flatnonzero(held):
        d = np.linalg.norm(qc - cams[h].center, axis=1)
        near = [int(j) for j in qi[d <= STEP[plan.kind]] if _angle(cams[h], cams[j]) <= TURN]
        assert near, cams[h].name
        close |= vis[h] & vis[near].any(axis=0)
    assert close.all(), np.flatnonzero(~close)
    return qv, hv


@pytest.mark.parametrize("kind,n,seed,k", [("city", 10_000, 0, None), ("city", 30_011, 7, 40),
                                           ("city", 1_000_000, 0, None), ("city", 50_000, 3, 12),
                                           ("indoor", 20_000, 0, None), ("indoor", 5_000, 1, 16),
                                           ("street", 60_000, 0, None), ("street", 20_000, 9, 24)])
def test_every_instance_has_heldout_and_query_views(kind, n, seed, k):
    plan = make_plan(kind, n, seed, n_cameras=k)
    check_coverage(plan)
    r = plan.report
    assert r["without_heldout_view"] == 0 and r["without_close_heldout"] == 0 and r["min_query_views"] >= 3
    assert r["heldout_aligned"] and r["heldout_cameras"] == -(-len(plan.cameras) // 8)
    assert r["heldout_max_offset_m"] <= STEP[kind] and r["heldout_max_turn_deg"] <= TURN
    if k is not None:
        assert len(plan.cameras) >= k


def test_files_report_view_counts(tmp_path):
    plan = synth_scene("city", 12_000, 2, tmp_path)
    cams = read_cameras_json(tmp_path / "cameras.json")
    qv, hv = check_coverage(plan, cams)
    doc = json.loads((tmp_path / "instances.json").read_text())
    assert set(doc) == {"scene", "instances"}
    for e in doc["instances"]:
        assert set(e) == {"id", "category", "text", "attributes", "count"}
        assert e["attributes"]["views"] == qv[e["id"]] >= 3
        assert e["attributes"]["heldout_views"] == hv[e["id"]] >= 1


def test_plan_is_deterministic():
    a, b = make_plan("city", 1_000_000, 0), make_plan("city", 1_000_000, 0)
    assert [c.name for c in a.cameras] == [c.name for c in b.cameras]
    assert all(np.array_equal(x.R, y.R) and np.array_equal(x.t, y.t) for x, y in zip(a.cameras, b.cameras))
    assert a.instances_json() == b.instances_json()


@given(st.integers(1, 60), st.data())
@settings(max_examples=200, deadline=None)
def test_interleave_order_places_every_view_once(n_query, data):
    """Held-out view m at position 8m whenever ceil(Q / 7) <= H <= Q // 7 + 1, its source right after it
    unless placed earlier; every query view exactly once."""
    H = data.draw(st.integers(-(-n_query // 7), n_query // 7 + 1))
    sources = sorted(data.draw(st.lists(st.integers(0, n_query - 1), min_size=H, max_size=H)))
    order = interleave_order(sources, n_query)
    assert sorted(j for k, j in order if k == "q") == list(range(n_query))
    assert [j for k, j in order if k == "h"] == list(range(H))
    assert [p for p, (k, _) in enumerate(order) if k == "h"] == [8 * m for m in range(H)]
    seen = set()
    for p, (k, j) in enumerate(order):
        if k == "h" and sources[j] not in seen:
            assert order[p + 1] == ("q", sources[j])
        elif k == "q":
            seen.add(j)
