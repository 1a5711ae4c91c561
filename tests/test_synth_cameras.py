"""qg synth camera planning: every instance is clearly visible in >= 1 held-out view (index % 8 == 0) and
>= 3 query views, and each such held-out view is a small perturbation of a query view that sees it too."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from qg_dist.cameras.inria_json import read_cameras_json
from qg_dist.synth import build
from qg_dist.synth.build import make_plan, synth_scene
from qg_dist.synth.visibility import visibility_matrix

STEP = {"city": 2.0, "indoor": 0.5}  # metres: a held-out view's distance to its nearest query view
TURN = 6.0  # degrees


def _angle(a, b) -> float:
    c = float(np.asarray(a.R)[2] @ np.asarray(b.R)[2])
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def check_coverage(plan, cams=None):
    cams = plan.cameras if cams is None else cams
    vis = visibility_matrix(cams, build._scenery(plan.layout))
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
                                           ("indoor", 20_000, 0, None), ("indoor", 5_000, 1, 16)])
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
