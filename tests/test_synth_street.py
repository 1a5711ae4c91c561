"""qg synth street: file contracts, determinism, sparse budgets, touching objects, views at 320x240."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from plyfile import PlyData

from qg_dist.cameras.inria_json import read_cameras_json
from qg_dist.scene.ply_write import inria_property_names
from qg_dist.synth import street
from qg_dist.synth.build import KINDS, generate_scene, make_plan, synth_scene, write_outputs
from qg_dist.synth.camera_plan import RULES, scenery
from qg_dist.synth.layout import CLASSES, finalize
from qg_dist.synth.visibility import visibility_matrix

FILES = ("scene.ply", "labels.npy", "instances.json", "cameras.json")
N_SPARSE = 60_000
THIN = ("street lamp", "traffic light", "pole", "sign", "bollard")


@pytest.fixture(scope="module")
def sparse(tmp_path_factory):
    """The sparse regime: 60k Gaussians, 320x240 views."""
    out = tmp_path_factory.mktemp("street")
    plan = synth_scene("street", N_SPARSE, 2, out, width=320, height=240)
    return out, plan


def _bytes(d):
    return {f: (d / f).read_bytes() for f in FILES}


def _by_category(insts) -> dict[str, list]:
    out: dict[str, list] = {}
    for i in insts:
        out.setdefault(i.category, []).append(i)
    return out


def test_files_exact_n_and_ply_contract(sparse):
    out, plan = sparse
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)
    v = PlyData.read(str(out / "scene.ply"))["vertex"]
    assert v.count == N_SPARSE
    assert [p.name for p in v.properties] == inria_property_names(0, False)
    labels = np.load(out / "labels.npy")
    assert labels.dtype == np.int32 and labels.shape == (N_SPARSE,)
    cams = read_cameras_json(out / "cameras.json")
    assert all((c.width, c.height) == (320, 240) for c in cams)
    assert [c.id for c in cams] == list(range(len(cams)))


def test_labels_match_instances_and_classes(sparse):
    out, plan = sparse
    labels = np.load(out / "labels.npy")
    doc = json.loads((out / "instances.json").read_text())
    inst = doc["instances"]
    assert doc["scene"] == f"synth-street-n{N_SPARSE}-seed2"
    assert [i["id"] for i in inst] == list(range(len(inst)))
    texts = [i["text"] for i in inst]
    assert len(set(texts)) == len(texts) and all(texts)
    counts = np.bincount(labels[labels >= 0], minlength=len(inst))
    assert counts.tolist() == [i["count"] for i in inst] and counts.min() > 0
    assert labels.min() == -1 and labels.max() == len(inst) - 1
    cats = {i["category"] for i in inst}
    assert {"building", "car", "tree", "street lamp", "traffic light", "pole", "sign", "bollard"} <= cats
    classes = {i["attributes"]["class"] for i in inst}
    assert classes <= set(CLASSES) and {"building", "vehicle", "tree", "thin"} <= classes
    assert all(i["attributes"]["class"] == "thin" for i in inst if i["category"] in THIN)
    # the file order is a shuffle: neighbours in the file are no likelier to share a label than at random
    p = np.bincount(labels + 1) / len(labels)
    assert np.mean(labels[1:] == labels[:-1]) < (p ** 2).sum() + 0.02


def test_every_instance_seen_by_3_query_and_a_heldout_view(sparse):
    out, plan = sparse
    cams = read_cameras_json(out / "cameras.json")
    vis = visibility_matrix(cams, scenery(plan.layout))
    assert np.array_equal(vis, plan.visibility)
    held = np.arange(len(cams)) % 8 == 0
    assert all(c.name.endswith("_heldout") == h for c, h in zip(cams, held))
    assert vis[~held].sum(axis=0).min() >= 3
    assert vis[held].sum(axis=0).min() >= 1
    r = plan.report
    assert r["without_close_heldout"] == 0 and r["heldout_aligned"]
    assert r["heldout_max_offset_m"] <= 1.05 * RULES["street"].heldout_step * math.hypot(1.0, 0.2)
    doc = json.loads((out / "instances.json").read_text())
    qv, hv = plan.view_counts()
    assert [e["attributes"]["views"] for e in doc["instances"]] == qv.tolist()
    assert [e["attributes"]["heldout_views"] for e in doc["instances"]] == hv.tolist()


def test_deterministic_and_seed_dependent(tmp_path, sparse):
    out, plan = sparse
    synth_scene("street", N_SPARSE, 2, tmp_path / "a", width=320, height=240, bucket_bytes=256 << 10)
    assert _bytes(tmp_path / "a") == _bytes(out)  # also through 16 bucket files instead of memory
    other = make_plan("street", N_SPARSE, 3, width=320, height=240)
    assert [(i.text, i.center) for i in other.layout.instances] != [(i.text, i.center) for i in plan.layout.instances]


def test_sparse_budgets_at_60k_dense_at_1e6():
    """At N = 60k a car gets ~150-250 Gaussians (vans a little more), a street lamp ~60-100, other thin
    objects fewer than a car; the same layout at N = 1e6 gets ~16.7 times as many."""
    small, big = make_plan("street", N_SPARSE, 0), make_plan("street", 1_000_000, 0)
    assert [(i.text, i.center, i.size) for i in small.layout.instances] == \
        [(i.text, i.center, i.size) for i in big.layout.instances]  # the layout does not grow with N
    cat = _by_category(small.layout.instances)
    cars = [i.count for i in cat["car"]]
    lamps = [i.count for i in cat["street lamp"]]
    assert 150 <= min(cars) and max(cars) <= 290 and 170 <= np.median(cars) <= 230
    assert 60 <= min(lamps) and max(lamps) <= 100
    for c in THIN:
        assert np.median([i.count for i in cat[c]]) < np.median(cars), c
    assert max(i.count for i in cat["bollard"]) < 40
    assert min(i.count for i in cat["building"]) > max(cars)
    ratio = np.array([b.count / s.count for s, b in zip(small.layout.instances, big.layout.instances)])
    assert np.all(np.abs(ratio - 1e6 / N_SPARSE) < 0.1 * 1e6 / N_SPARSE)
    assert min(i.count for i in big.layout.instances if i.category == "car") > 2500


@pytest.mark.parametrize("seed", [0, 5])
def test_objects_touch(seed):
    L = street.street_layout(N_SPARSE, seed)
    cat = _by_category(L.instances)
    kerb = [i for i in cat["car"] if i.attributes.get("parked") == "kerb"]
    assert len(kerb) >= 10
    for c in kerb:  # flank on the kerb line
        assert abs(abs(c.center[1]) + c.size[1] / 2 - (street.RH - 0.03)) < 1e-9
    gaps = []
    for s in (1, -1):
        row = sorted((c for c in kerb if np.sign(c.center[1]) == s), key=lambda c: c.center[0])
        gaps += [(b.center[0] - b.size[0] / 2) - (a.center[0] + a.size[0] / 2) for a, b in zip(row[:-1], row[1:])]
    assert min(gaps) >= 0.0 and sum(g < 0.05 for g in gaps) >= 2  # bumper to bumper, never overlapping
    alley = [c for c in cat["car"] if c.attributes.get("parked") == "alley"]
    walls = [a[0] for a in L.meta["alleys"]]
    assert alley and all(min(abs(c.center[0] - c.size[1] / 2 - w) for w in walls) < 0.05 for c in alley)
    trees = cat["tree"]
    in_crown = [lp for lp in cat["street lamp"] if lp.attributes.get("touches") == "tree crown"]
    assert len(in_crown) == 2  # one per side
    for lp in in_crown:
        pole = (lp.center[0], math.copysign(street.RH + 0.45, lp.center[1]))
        assert min(math.dist(pole, t.center[:2]) - t.size[0] / 2 for t in trees) < 0.0
    b = sorted(cat["building"], key=lambda i: (np.sign(i.center[1]), i.center[0]))
    shared = sum(abs((p.center[0] + p.size[0] / 2) - (q.center[0] - q.size[0] / 2)) < 1e-9
                 and np.sign(p.center[1]) == np.sign(q.center[1]) for p, q in zip(b[:-1], b[1:]))
    assert shared >= 5 and shared == sum(len(i.attributes["touching"]) for i in b) / 2
    on_sidewalk = [i for c in THIN for i in cat[c]] + trees
    for i in on_sidewalk:  # standing on the sidewalk surface
        assert abs(i.center[2] - i.size[2] / 2 - street.KERB) < 0.05, i.text


@pytest.mark.parametrize("seed", range(6))
def test_views_at_320x240_for_many_seeds(seed):
    """Whatever the seed draws (an alley car, a lamp in a crown, a pole by a wall): >= 3 query views and a
    held-out view next to a query view that sees the instance too."""
    r = make_plan("street", 20_000, 10 + seed, width=320, height=240).report
    assert r["min_query_views"] >= 3 and r["without_heldout_view"] == 0 and r["without_close_heldout"] == 0
    assert r["heldout_aligned"]


@given(st.floats(1.0, 20.0), st.floats(1.0, 30.0), st.floats(1.0, 20.0), st.floats(1.0, 30.0))
@settings(max_examples=80, deadline=None)
def test_side_face_pieces_cover_what_the_neighbour_leaves(d, h, dn, hn):
    pieces = street.side_face_pieces(d, h, dn, hn)
    area = sum((d1 - d0) * (z1 - z0) for d0, d1, z0, z1 in pieces)
    assert area == pytest.approx(d * h - min(d, dn) * min(h, hn))
    for d0, d1, z0, z1 in pieces:
        assert 0 <= d0 < d1 <= d and 0 <= z0 < z1 <= h
        assert d0 >= dn or z0 >= hn  # outside the neighbour
    if len(pieces) == 2:  # disjoint
        (a0, a1, _, _), (b0, b1, _, _) = pieces
        assert a1 <= b0


def test_sh_degree_and_default_size(tmp_path):
    plan = make_plan("street", 4_000, 1, sh_degree=3, n_cameras=16)
    assert all((c.width, c.height) == (640, 480) for c in plan.cameras)
    write_outputs(plan, tmp_path)
    v = PlyData.read(str(tmp_path / "scene.ply"))["vertex"]
    assert v.count == 4_000 and len(v.properties) == 14 + 45
    scene, labels = generate_scene(plan)
    assert np.array_equal(labels, np.load(tmp_path / "labels.npy"))
    assert np.abs(scene.sh[:, 1:]).max() > 0.01


def test_no_needles_on_small_discs():
    """Street patches bound the aspect ratio of curved cells (Material.max_aspect): a cap or signal light
    drawn with one or two Gaussians is a blob, not a needle as long as its circumference."""
    from qg_dist.synth.primitives import FRUSTUM, _sample_frustum

    L = street.street_layout(N_SPARSE, 0)
    small = [(p, c) for p, c in finalize(L, N_SPARSE) if p.kind == FRUSTUM and 1 <= c <= 3 and p.label >= 0]
    assert len(small) > 20
    worst_bounded = worst_free = 0.0
    for p, c in small:
        for aspect, free in ((street.MAX_ASPECT, False), (0.0, True)):
            q = dataclasses.replace(p, mat=dataclasses.replace(p.mat, max_aspect=aspect))
            du, dv = _sample_frustum(q, c, np.random.default_rng(0))[3:5]
            r = float(np.max(np.maximum(du / dv, dv / du)))
            if free:
                worst_free = max(worst_free, r)
            else:
                worst_bounded = max(worst_bounded, r)
    assert worst_bounded <= street.MAX_ASPECT + 1e-9
    assert worst_free > 3.0  # without the bound these cells are needles


def test_all_regimes_carry_coarse_classes():
    for kind in KINDS:
        plan = make_plan(kind, 8_000, 1, n_cameras=12)
        classes = [i.attributes["class"] for i in plan.layout.instances]
        assert set(classes) <= set(CLASSES), kind
        doc = plan.instances_json()
        assert all(e["attributes"]["class"] == c for e, c in zip(doc["instances"], classes))
    with pytest.raises(ValueError, match="coarse class"):
        from qg_dist.synth.layout import coarse_class

        coarse_class("spaceship")
