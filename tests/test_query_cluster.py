"""Grid DBSCAN against scikit-learn, and the multi-stage clustering on scenes with known answers."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.cluster import DBSCAN

from qg_dist.query.cluster import ClusterParams, multi_stage, multi_stage_all, single_hdbscan
from qg_dist.query.dbscan import dbscan


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), eps=st.floats(0.05, 1.5), ms=st.integers(1, 15))
def test_grid_dbscan_equals_sklearn(seed, eps, ms):
    rng = np.random.default_rng(seed)
    pts = np.concatenate([rng.normal(c, 0.3, (rng.integers(5, 200), 3)) for c in rng.uniform(-4, 4, (4, 3))]
                         + [rng.uniform(-6, 6, (50, 3))])
    ours = dbscan(pts, eps, ms)
    ref = DBSCAN(eps=eps, min_samples=ms).fit(pts)
    core = np.zeros(len(pts), bool)
    core[ref.core_sample_indices_] = True
    # identical partition of core points (labels up to renaming), identical noise set
    pairs = set(zip(ours[core].tolist(), ref.labels_[core].tolist()))
    assert len(pairs) == len(set(ours[core].tolist())) == len(set(ref.labels_[core].tolist()))
    np.testing.assert_array_equal(ours == -1, ref.labels_ == -1)
    # a border point belongs to a cluster that one of its core neighbours is in
    for i in np.flatnonzero(~core & (ours >= 0)):
        near = np.flatnonzero(core & (np.linalg.norm(pts - pts[i], axis=1) <= eps))
        assert ours[i] in set(ours[near].tolist())


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), eps=st.floats(0.05, 1.5), ms=st.integers(1, 15))
def test_cell_kernels_give_the_per_point_kernels_labels(seed, eps, ms):
    """The fast kernels (neighbour cells once per cell, each core pair once, a border point stops at its
    first core neighbour) against the plain per-point ones: the very same labels, duplicates included."""
    rng = np.random.default_rng(seed)
    pts = np.concatenate([rng.normal(c, 0.2, (rng.integers(5, 600), 3)) for c in rng.uniform(-3, 3, (5, 3))]
                         + [rng.uniform(-6, 6, (100, 3))])
    pts = np.concatenate([pts, pts[: len(pts) // 5]])  # exact duplicates: zero distances, shared cells
    np.testing.assert_array_equal(dbscan(pts, eps, ms), dbscan(pts, eps, ms, kernels="points"))


def test_a_border_point_between_two_clusters_goes_where_the_reference_puts_it():
    """Two dense blobs and, between them, points within eps of a core point of each (border points of two
    clusters): the fast kernels assign each as the per-point kernels do (its first core neighbour in the
    scan order), and the blobs stay two clusters."""
    rng = np.random.default_rng(7)
    a = rng.normal([0.0, 0.0, 0.0], 0.05, (200, 3))
    b = rng.normal([1.0, 0.0, 0.0], 0.05, (200, 3))
    bridge = np.array([[0.49, 0.0, 0.0], [0.5, 0.0, 0.0], [0.51, 0.0, 0.0]])
    pts = np.concatenate([a, b, bridge])
    for eps in (0.38, 0.4, 0.42):
        ours = dbscan(pts, eps, 50)
        np.testing.assert_array_equal(ours, dbscan(pts, eps, 50, kernels="points"))
        assert ours[0] != ours[200] and ours[0] >= 0 and ours[200] >= 0
        assert (ours[400:] >= 0).all()  # the bridge: border points of one cluster or the other


def test_cell_kernels_on_a_dense_surface_and_without_core_points():
    rng = np.random.default_rng(3)
    wall = np.c_[rng.uniform(0, 20, 20_000), np.zeros(20_000), rng.uniform(0, 10, 20_000)]
    for eps, ms in ((0.15, 9), (0.05, 9), (0.5, 1)):
        ours = dbscan(wall, eps, ms)
        np.testing.assert_array_equal(ours, dbscan(wall, eps, ms, kernels="points"))
    assert (dbscan(wall, 1e-4, 3) == -1).all()  # no core point: all noise, as the reference says
    np.testing.assert_array_equal(dbscan(wall, 1e-4, 3), dbscan(wall, 1e-4, 3, kernels="points"))


def _object_with_clutter(rng):
    obj = rng.uniform([0, 0, 0], [4, 2, 1.5], (3000, 3))  # a car-sized box
    road = np.c_[rng.uniform(-3, 7, (1500, 2)), rng.normal(-0.2, 0.02, 1500)]  # attached ground patch
    far = rng.normal([30, 30, 5], 1.0, (800, 3))  # another object hit by a bad mask
    floaters = rng.uniform(-40, 40, (200, 3))
    pts = np.concatenate([obj, road, far, floaters])
    truth = np.zeros(len(pts), bool)
    truth[:3000] = True
    return pts, truth


def test_multi_stage_recovers_the_object():
    rng = np.random.default_rng(0)
    pts, truth = _object_with_clutter(rng)
    idx, trace = multi_stage(pts, ClusterParams.of())
    got = np.zeros(len(pts), bool)
    got[idx] = True
    iou = (got & truth).sum() / (got | truth).sum()
    assert iou > 0.8, (iou, trace)
    assert len(trace.sizes) == 3 and trace.sizes[0] >= trace.sizes[1] >= trace.sizes[2]


def test_multi_instance_returns_each_blob():
    rng = np.random.default_rng(1)
    blobs = [rng.normal(c, 0.5, (n, 3)) for c, n in (((0, 0, 0), 900), ((20, 0, 0), 600), ((0, 20, 0), 300))]
    pts = np.concatenate(blobs + [rng.uniform(-30, 30, (100, 3))])
    found = multi_stage_all(pts)
    assert len(found) == 3
    assert [len(f) for f in found] == sorted([len(f) for f in found], reverse=True)
    assert found[0].max() < 900 and 900 <= found[1].min() and found[1].max() < 1500
    import qg_dist.util.threads as threads  # the clusters are tightened on threads: one thread, the same

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(threads, "workers", lambda: 1)
        assert all(np.array_equal(a, b) for a, b in zip(multi_stage_all(pts), found))


def test_multi_instance_with_views_keeps_small_supported_instances_and_drops_blobs():
    """With the views (query.multi_support): a 12-point object every view that sees it lifts comes back,
    far below the size floor; a big structure one view's blob lifted (visible in four) does not, nor does
    it come back by size alone when it is below the floor; parts the views lift stay whole."""
    from qg_dist.query.cluster import _sub_hits, split_views

    rng = np.random.default_rng(3)
    big = rng.normal((0, 0, 0), 0.5, (900, 3))  # an object: every view lifts it
    small = rng.normal((20, 0, 0), 0.15, (12, 3))  # a bollard: too small for the floor
    blob = rng.normal((0, 20, 0), 0.4, (200, 3))  # ground one view's stray blob took
    pts = np.concatenate([big, small, blob])
    n_big, n_small = len(big), len(small)
    i_big, i_small = np.arange(n_big), np.arange(n_big, n_big + n_small)
    i_blob = np.arange(n_big + n_small, len(pts))
    cat = np.concatenate
    # five views: the blob's view lifts it (and the small object); the blob is visible in four
    hits = [i_big, cat([i_big, i_small]), cat([i_small, i_blob]), i_big, i_small[:0]]
    seen = [cat([i_big, i_blob]), cat([i_big, i_small]), cat([i_small, i_blob]), cat([i_big, i_blob]), i_blob]
    p = ClusterParams.of()
    without = multi_stage_all(pts, p, min_size=300, min_fraction=0.0)
    assert len(without) == 1 and set(without[0].tolist()) <= set(i_big.tolist())  # the floor: the big object only
    found = multi_stage_all(pts, p, min_size=300, min_fraction=0.0, view_hits=hits, view_seen=seen)
    got = sorted(tuple(sorted(set(f.tolist()))) for f in found)
    assert len(found) == 2 and any(set(f.tolist()) <= set(i_small.tolist()) and len(f) >= 10 for f in found), got
    assert not any(set(f.tolist()) & set(i_blob.tolist()) for f in found)
    # split_views = _sub_hits per cluster
    members = [i_big, i_small, i_blob]
    for k, m in enumerate(members):
        want = _sub_hits(hits, m, len(pts))
        assert all(np.array_equal(a, b) for a, b in zip(split_views(members, len(pts), hits)[k], want))


def test_hdbscan_baseline_and_degenerate_inputs():
    rng = np.random.default_rng(2)
    pts = np.concatenate([rng.normal(0, 0.3, (400, 3)), rng.normal(10, 0.3, (100, 3))])
    assert set(single_hdbscan(pts).tolist()) <= set(range(400))
    assert multi_stage(np.zeros((3, 3)))[0].tolist() == [0, 1, 2]
    assert multi_stage(np.zeros((50, 3)))[0].size == 50  # all identical: kNN scale 0, keep all
    assert dbscan(np.empty((0, 3)), 1.0, 3).size == 0


def test_an_elongated_object_survives_phases_2_and_3_when_the_views_support_it():
    """A pole (a thin line of Gaussians) with a compact head: halving eps breaks the pole into pieces, and
    the paper's SelectTightest keeps one compact piece; the view-supported phases keep every piece the
    views lift, and still drop a blob only one view lifted."""
    from qg_dist.config import QueryConfig

    rng = np.random.default_rng(3)
    pole = np.c_[rng.normal(0, 0.03, 70), rng.normal(0, 0.03, 70), np.linspace(0, 7, 70)]
    head = rng.normal((0.3, 0, 7.1), 0.08, (25, 3))
    blob = rng.normal((0.0, 0.0, 3.0), 0.05, (30, 3)) + (0.5, 0, 0)  # touching the pole, lifted once
    pts = np.concatenate([pole, head, blob])
    obj = np.arange(95)
    hits = [obj[rng.random(95) < 0.8] for _ in range(12)] + [np.arange(95, 125)]
    q = QueryConfig()
    idx, _ = multi_stage(pts, ClusterParams.of(q), view_hits=hits)
    assert np.isin(obj, idx).mean() > 0.9 and not np.isin(np.arange(95, 125), idx).any()
    import dataclasses

    tight, _ = multi_stage(pts, ClusterParams.of(dataclasses.replace(q, phase2_select="tightest")), view_hits=hits)
    assert np.isin(obj, tight).mean() < 0.6  # what the issue measured on thin lamps


def _lamp():
    """A lamp DBSCAN cuts in two: a head (400 points) and a thin pole (101) whose top comes within eps of
    the head's border points only, and a supported blob far away (120)."""
    rng = np.random.default_rng(0)
    head = rng.normal((0, 0, 2.3), 0.1, (400, 3))
    t = np.linspace(0, 1.92, 100)
    pole = np.c_[0.01 * rng.normal(size=100), 0.01 * rng.normal(size=100), t]
    blob = rng.normal((3, 0, 2.3), 0.1, (120, 3))
    return np.concatenate([head, pole, blob])


def test_phase1_takes_a_thin_part_cut_off_at_its_joint_when_the_views_that_see_it_lift_it():
    from qg_dist.query.cluster import ClusterParams, knn_scale, multi_stage
    from qg_dist.query.dbscan import dbscan

    pts = _lamp()
    p = replace(ClusterParams.of(), peer_join=False)  # the blob: a peer (its own test)
    labels = dbscan(pts, knn_scale(pts, p.knn_k, p.eps_quantile), p.min_samples)
    assert len(set(labels[:400]) - {-1}) == 1 and len(set(labels[400:500]) - {-1}) == 1
    assert labels[450] != labels[0]  # the precondition: the pole is a cluster of its own
    head, pole, blob = np.arange(400), np.arange(400, 500), np.arange(500, 620)
    # 8 views lift the head; 3 of them see the pole and lift it; 6 see the blob, 5 lift it (a second object)
    hits = [head if v >= 3 else np.concatenate([head, pole]) for v in range(8)]
    hits = [np.concatenate([h, blob]) if v < 5 else h for v, h in enumerate(hits)]
    seen = [np.concatenate([head, pole, blob]) if v < 3 else np.concatenate([head, blob]) if v < 6 else head
            for v in range(8)]
    without, _ = multi_stage(pts, p, view_hits=hits)
    with_seen, trace = multi_stage(pts, p, view_hits=hits, view_seen=seen)
    assert np.isin(without, pole).sum() == 0  # 3 of 8 views: under the quorum, and cut off anyway
    assert np.isin(with_seen, pole).sum() >= 95 and np.isin(with_seen, head).sum() >= 360
    assert np.isin(with_seen, blob).sum() == 0  # supported, but not within eps: another object
    off = replace(p, visible_support=False)
    assert np.array_equal(multi_stage(pts, off, view_hits=hits, view_seen=seen)[0], without)


def test_support_by_visibility_needs_most_of_the_views_that_see_a_cluster_and_two_of_them():
    from qg_dist.query.cluster import _supported

    labels = np.repeat(np.arange(4), 10)
    idx = [np.arange(10 * c, 10 * c + 10) for c in range(4)]
    # cluster 0: the body, lifted by 8 views; 1: lifted by 3 of the 3 that see it; 2: by 2 of 6 (a blob);
    # 3: by 1 of 1 (seen once: never corroborated)
    hits = [np.concatenate([idx[0]] + ([idx[1]] if v < 3 else []) + ([idx[2]] if v < 2 else [])
                           + ([idx[3]] if v == 0 else [])) for v in range(8)]
    seen = [np.concatenate([idx[0]] + ([idx[1]] if v < 3 else []) + ([idx[2]] if v < 6 else [])
                           + ([idx[3]] if v == 0 else [])) for v in range(8)]
    assert _supported(labels, hits, 0.5, None).tolist() == [True, False, False, False]
    assert _supported(labels, hits, 0.5, seen).tolist() == [True, True, False, False]


def test_mask_components_equal_the_flood_fill_reference():
    from qg_dist.query.mask_parts import _components, components, components_reference

    rng = np.random.default_rng(3)
    for trial in range(25):
        g = rng.random((int(rng.integers(1, 30)), int(rng.integers(1, 30)))) < rng.uniform(0.05, 0.6)
        np.testing.assert_array_equal(_components(g), components_reference(g))
        np.testing.assert_array_equal(components(g), components_reference(g))  # on the box: the same labels
    diag = np.eye(4, dtype=bool)  # 8-connected: a diagonal is one component
    assert components(diag).max() == 0 and components(np.zeros((3, 3), bool)).max() == -1


def _split_lamp_views():
    """A lamp whose pole no Gaussian of which won a pixel: a head (300 points, z ~ 4) and a base (150, z ~ 0.5)
    3.5 m apart, and a second lamp's head 3 m to the side (200). Six cameras on an arc in front look at the
    first lamp; the mask of the first lamp runs from its head to its base in every view (the pole is in the
    mask), the second lamp is masked in the views that show it, as a component of its own."""
    from qg_dist.cameras.model import Camera
    from qg_dist.query.consistency import view_mask
    from qg_dist.query.consistency import project_pixels

    rng = np.random.default_rng(5)
    head = rng.normal((0, 0, 4.0), 0.15, (300, 3))
    base = rng.normal((0, 0, 0.5), 0.12, (150, 3))
    other = rng.normal((3.0, 0, 4.0), 0.15, (200, 3))
    pts = np.concatenate([head, base, other])
    views = []
    for k in range(6):
        a = np.radians(40 + 20 * k)  # in front: the two lamps apart in every view
        cam = Camera.look_at(f"c{k}", (12 * np.cos(a), 12 * np.sin(a), 2.2), (0, 0, 2.2), width=160, height=120,
                             fov_x_deg=50)
        mask = np.zeros((120, 160), bool)
        u, v, ok = project_pixels(pts, cam)
        for part in (np.arange(0, 450), np.arange(450, 650)):
            uu, vv = u[part][ok[part]], v[part][ok[part]]
            mask[max(vv.min() - 1, 0): vv.max() + 2, max(uu.min() - 1, 0): uu.max() + 2] = True  # a box per lamp
        views.append(view_mask(cam, mask, 1, 1.0, np.arange(0), np.arange(0)))
    return pts, views


def test_phase1_joins_the_parts_the_masks_join_and_not_another_object():
    from qg_dist.query.cluster import ClusterParams, knn_scale, multi_stage
    from qg_dist.query.dbscan import dbscan
    from qg_dist.query.mask_parts import components, lifted_parts

    pts, views = _split_lamp_views()
    head, base, other = np.arange(300), np.arange(300, 450), np.arange(450, 650)
    p = replace(ClusterParams.of(), peer_join=False)  # its own test below
    labels = dbscan(pts, knn_scale(pts, p.knn_k, p.eps_quantile), p.min_samples)
    assert labels[0] != labels[350] and labels[0] != labels[500]  # three clusters, far apart in 3D
    # every view lifts and sees the head and the base; four of them also lift the other lamp (a second
    # object under a mask that takes both: supported, but its own component)
    hits = [np.concatenate([head, base] + ([other] if v < 4 else [])) for v in range(6)]
    seen = [np.concatenate([head, base, other]) for _ in range(6)]
    assert all(components(vm.grown).max() >= 1 for vm in views[:4])  # the two lamps apart in the masks
    parts = lifted_parts(views, pts, hits)
    got, _ = multi_stage(pts, p, view_hits=hits, view_seen=seen, view_parts=parts)
    assert np.isin(head, got).mean() > 0.9 and np.isin(base, got).mean() > 0.9
    assert np.isin(other, got).sum() == 0
    without, _ = multi_stage(pts, p, view_hits=hits, view_seen=seen)
    assert np.isin(base, without).sum() == 0  # without the masks' parts: the head alone
    # a mask that keeps the base apart (a view where the pole is hidden) in most views: no join
    cut = [np.where(np.isin(h, base), -1, q) if v < 5 else q for v, (h, q) in enumerate(zip(hits, parts))]
    apart, _ = multi_stage(pts, p, view_hits=hits, view_seen=seen, view_parts=cut)
    assert np.isin(base, apart).sum() == 0


def test_hull_join_takes_a_side_other_views_lift_and_not_an_object_the_masks_keep_apart():
    from qg_dist.query.cluster import ClusterParams, multi_stage
    from qg_dist.query.consistency import consistency, covering
    from qg_dist.query.mask_parts import lifted_parts

    pts, views = _split_lamp_views()
    head, base, other = np.arange(300), np.arange(300, 450), np.arange(450, 650)
    for k, vm in enumerate(views):  # the masks know the ids each view's mask covers
        vm.inside = np.sort(np.concatenate([head, other]) if k < 4 else base)
        vm.visible = vm.inside
    # views 0-3 lift (and show) the head and the other lamp, views 4-5 the base alone: no view lifts
    # both the head and the base; the base is inside the masks of views 0-3 (the pole's box takes it)
    hits = [np.concatenate([head, other]) if v < 4 else base for v in range(6)]
    seen = hits
    p = replace(ClusterParams.of(), peer_join=False)  # its own test below

    def hull(core):
        shown = covering(views, core)
        return lambda idx: consistency(idx, pts[idx], shown)

    parts = lifted_parts(views, pts, hits)
    got, _ = multi_stage(pts, p, view_hits=hits, view_seen=seen, view_parts=parts, hull=hull)
    assert np.isin(head, got).mean() > 0.9 and np.isin(base, got).mean() > 0.9
    assert np.isin(other, got).sum() == 0  # inside the masks too, but its own region where both are lifted
    without, _ = multi_stage(pts, p, view_hits=hits, view_seen=seen, view_parts=parts)
    assert np.isin(base, without).sum() == 0
    blind, _ = multi_stage(pts, p, view_hits=hits, view_seen=seen, hull=hull)  # no mask parts: nothing keeps
    assert np.isin(other, blind).mean() > 0.9  # the other lamp apart (what the separation check is for)


@pytest.mark.parametrize("seed", range(4))
def test_attach_equals_its_brute_force_reference(seed):
    """Parts join the large cluster they touch (through other parts, transitively); the rest stay alone."""
    from qg_dist.query.attach import attach, attach_reference

    rng = np.random.default_rng(seed)
    centres = rng.uniform(0, 10, (12, 3))
    pts = np.concatenate([c + 0.3 * rng.normal(size=(rng.integers(5, 40), 3)) for c in centres])
    sizes = [len(a) for a in np.array_split(np.arange(len(pts)), 12)]
    labels = np.repeat(np.arange(12), sizes)
    labels[rng.random(len(pts)) < 0.05] = -1  # noise: never joined through
    mains, parts = [0, 3, 7], [1, 2, 4, 5, 6, 8, 9, 10, 11]
    for eps in (0.3, 1.0, 2.5):
        got = attach(pts, labels, mains, parts, eps)
        assert got == attach_reference(pts, labels, mains, parts, eps), eps
        assert all(got[m] == m for m in mains) and set(got) == set(mains + parts)
    pts[labels == 11] += 100.0  # far from every box: on its own unless eps reaches it
    assert attach(pts, labels, mains, parts, 1000.0)[11] in mains  # everything touches at that eps
    small = attach(pts, labels, mains, parts, 1e-3)  # nothing touches: boxes only
    assert small == attach_reference(pts, labels, mains, parts, 1e-3) and small[11] == 11


def test_peer_join_takes_a_large_part_every_view_lifts_and_not_small_pieces_or_another_object():
    """query.peer_join: a lamp whose pole no view sees (a canopy hides it): head and base far apart, both
    lifted in every view that sees them; a small far piece lifted as well (a stand's foot under a leaking
    mask: < min_sub_fraction of the head); another object lifted by 4 of the 6 views that see it."""
    from qg_dist.query.cluster import ClusterParams, knn_scale, multi_stage
    from qg_dist.query.dbscan import dbscan

    rng = np.random.default_rng(3)
    head = rng.normal((0, 0, 4.0), 0.15, (300, 3))
    base = rng.normal((0, 0, 0.5), 0.12, (150, 3))
    foot = rng.normal((0, 1.5, 0.2), 0.03, (25, 3))
    other = rng.normal((3.0, 0, 4.0), 0.15, (200, 3))
    pts = np.concatenate([head, base, foot, other])
    H, B, F, O = np.arange(300), np.arange(300, 450), np.arange(450, 475), np.arange(475, 675)
    on = replace(ClusterParams.of(), peer_join=True)
    off = replace(on, peer_join=False)
    labels = dbscan(pts, knn_scale(pts, on.knn_k, on.eps_quantile), on.min_samples)
    assert len({labels[H[0]], labels[B[0]], labels[F[0]], labels[O[0]]}) == 4  # four clusters, far apart
    hits = [np.concatenate([H, B, F] + ([O] if v < 4 else [])) for v in range(6)]
    seen = [np.arange(len(pts)) for _ in range(6)]
    got, _ = multi_stage(pts, on, view_hits=hits, view_seen=seen)
    assert np.isin(H, got).mean() > 0.9 and np.isin(B, got).mean() > 0.9
    assert np.isin(F, got).sum() == 0  # lifted everywhere, but 25 points against the head's 300
    assert np.isin(O, got).sum() == 0  # competes (4 of 6 views), but not lifted where it is visible
    alone, _ = multi_stage(pts, off, view_hits=hits, view_seen=seen)
    assert np.isin(B, alone).sum() == 0 and np.isin(H, alone).mean() > 0.9  # off: the largest alone
    # the base seen by only 2 of the 6 views (the other 4 do not see it): under the quorum, not a peer
    few = [np.concatenate([H, B] if v < 2 else [H]) for v in range(6)]
    few_seen = [np.concatenate([H, B] if v < 2 else [H]) for v in range(6)]
    got, _ = multi_stage(pts[:450], on, view_hits=few, view_seen=few_seen)
    assert np.isin(B, got).sum() == 0
