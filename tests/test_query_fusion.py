"""Temporal fusion and its mean-distance estimator, against the exact O(|P||F|) computation."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qg_dist.query.fusion import fuse_views
from qg_dist.query.mean_distance import VoxelSummary, exact_mean_distance


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 3000), m=st.integers(1, 200),
       max_voxels=st.sampled_from([8, 64, 4096]), spread=st.floats(0.01, 100.0))
def test_estimate_within_its_bound_of_the_exact_mean(seed, n, m, max_voxels, spread):
    rng = np.random.default_rng(seed)
    f = rng.normal(0, spread, (n, 3)) + rng.choice([0.0, 5 * spread], (n, 1))
    p = rng.normal(0, 2 * spread, (m, 3))
    s = VoxelSummary.for_points(f[: max(1, n // 3)], max_voxels=max_voxels)
    s.add(f[: n // 3])
    s.add(f[n // 3:])  # two batches: the incremental path
    assert len(s.keys) <= max_voxels
    exact = exact_mean_distance(p, f)
    err = np.abs(s.estimate(p) - exact)
    assert err.max() <= s.bound * (1 + 1e-9) + 1e-12
    voxels = s.bound - s.rounding  # B, the voxel part of the bound (the rest: float32 rounding)
    assert voxels <= s.cell * np.sqrt(3) / 2 * (1 + 1e-9) or max_voxels < 4096  # coarsening adds moves


def test_estimator_is_close_in_practice():
    rng = np.random.default_rng(1)
    f = rng.uniform(0, 4, (20000, 3))
    p = rng.uniform(-2, 6, (500, 3))
    s = VoxelSummary.for_points(f)
    s.add(f)
    exact = exact_mean_distance(p, f)
    assert np.abs(s.estimate(p) - exact).max() / np.median(exact) < 0.01


def test_exact_reference_matches_numpy():
    rng = np.random.default_rng(2)
    p, f = rng.normal(size=(7, 3)), rng.normal(size=(11, 3))
    ref = np.linalg.norm(p[:, None] - f[None], axis=2).mean(1)
    np.testing.assert_allclose(exact_mean_distance(p, f), ref, rtol=1e-12)


def _view(rng, ids_obj, pos, outliers):
    keep = rng.random(len(ids_obj)) < 0.6
    out_ids = rng.choice(np.arange(10_000, 20_000), outliers, replace=False)
    out_pos = rng.uniform(-50, 50, (outliers, 3))
    return np.concatenate([ids_obj[keep], out_ids]), np.concatenate([pos[keep], out_pos])


def test_fusion_rejects_far_outliers_keeps_the_object():
    rng = np.random.default_rng(3)
    ids = np.arange(1000)
    pos = rng.normal(0, 1, (1000, 3))
    views = [(ids[:400], pos[:400])] + [_view(rng, ids, pos, 30) for _ in range(8)]
    res = fuse_views(views, eta=1.5, reject_cap=0.5)
    assert np.all(np.diff(res.ids) > 0)
    inlier = np.isin(res.ids, ids)
    assert inlier.sum() >= 950 and (~inlier).sum() <= 5
    np.testing.assert_array_equal(res.positions[inlier], pos[res.ids[inlier]])


def test_fusion_never_rejects_more_than_the_cap():
    rng = np.random.default_rng(4)
    p0 = (np.arange(100), rng.normal(0, 0.1, (100, 3)))
    far = (np.arange(100, 200), rng.normal(100, 0.1, (100, 3)))
    # all of `far` is equally distant: eta*median keeps all; make them spread so the threshold bites
    far_spread = (np.arange(100, 200), np.linspace(10, 1000, 100)[:, None] * np.ones(3))
    for cap in (0.0, 0.3, 0.9):
        res = fuse_views([p0, far_spread], eta=0.5, reject_cap=cap)
        assert res.kept_per_view[1] >= int(np.ceil((1 - cap) * 100))
    res = fuse_views([p0, far], eta=1.5, reject_cap=0.5)
    assert res.kept_per_view == [100, 100]


def test_fusion_skips_empty_views_and_dedups():
    a = (np.array([1, 2, 3]), np.zeros((3, 3)))
    res = fuse_views([(np.empty(0, np.int64), np.empty((0, 3))), a, a])
    assert res.ids.tolist() == [1, 2, 3] and res.candidates_per_view == [0, 3, 3]
    assert fuse_views([]).ids.size == 0
    with pytest.raises(ValueError):
        fuse_views([a], reject_cap=2.0)


def test_fusion_seed_is_the_view_other_views_agree_with_and_keeps_an_elongated_object():
    """A pole seen whole in one view and only its top in the first: from the first view, fusion rejects
    the pole's lower half in every later view (far from the top); from the view with the most Gaussians
    other views also lift, it keeps the pole. A view whose extra Gaussians no other view lifts (a stray
    blob) does not win the seed by them."""
    from qg_dist.query.fusion import fusion_order

    rng = np.random.default_rng(0)
    n = 400
    pole = np.column_stack([rng.normal(0, 0.05, n), rng.normal(0, 0.05, n), np.linspace(0, 8, n)])
    ids = np.arange(n, dtype=np.int64)
    top = ids[pole[:, 2] > 6.5]
    blob = np.arange(10_000, 10_600, dtype=np.int64)  # 600 Gaussians only the third view lifts
    lifted = [top, ids[::2], np.concatenate([top, blob]), ids[1::2], ids]
    assert fusion_order(lifted, "first") == [0, 1, 2, 3, 4]
    order = fusion_order(lifted, "support")
    assert order[0] == 4 and sorted(order) == [0, 1, 2, 3, 4] and order[1:] == [0, 1, 2, 3]
    assert fusion_order([p + 10**12 for p in lifted], "support") == order  # sparse ids: the sorted path
    positions = np.zeros((10_600, 3))
    positions[:n] = pole
    positions[10_000:] = rng.normal((30, 0, 4), 0.5, (600, 3))
    views = [(p, positions[p]) for p in lifted[:2] + lifted[3:]]  # without the blob view
    first = fuse_views(views).ids
    seeded = fuse_views([views[i] for i in fusion_order([v[0] for v in views], "support")]).ids
    assert len(first) < 0.8 * n and len(seeded) == n
    assert fusion_order([], "support") == [] and fusion_order([ids], "support") == [0]
    with pytest.raises(ValueError, match="seed"):
        fusion_order(lifted, "best")


def test_touching_is_within_a_voxel_of_the_summary_and_fusion_keeps_what_touches():
    rng = np.random.default_rng(1)
    s = VoxelSummary(0.5)
    s.add(np.array([[0.1, 0.1, 0.1], [5.2, 5.2, 5.2]]))
    q = np.array([[0.2, 0.2, 0.2], [0.9, -0.4, 0.6], [1.1, 0.2, 0.2], [5.9, 4.6, 5.4], [3.0, 3.0, 3.0],
                  [np.nan, 0, 0], [-0.6, 0.2, 0.2]])
    assert s.touching(q).tolist() == [True, True, False, True, False, False, False]
    ref = [bool(np.all(np.abs(np.floor(p / 0.5) - np.floor(k / 0.5)) <= 1)) for p in q[:5] for k in
           np.array([[0.1, 0.1, 0.1], [5.2, 5.2, 5.2]])]
    assert s.touching(q[:5]).tolist() == [any(ref[2 * i:2 * i + 2]) for i in range(5)]
    # a pole fused sparsely first: seen whole, its ends lie far from its mean (fusion rejects them) but against
    # what is fused; a blob far off is rejected either way
    n = 400
    pole = np.column_stack([rng.normal(0, 0.03, n), rng.normal(0, 0.03, n), np.linspace(0, 8, n)])
    ids = np.arange(n, dtype=np.int64)
    blob = rng.normal((40, 0, 4), 0.3, (50, 3))
    views = [(ids[::4], pole[::4]), (ids, pole),
             (np.concatenate([ids, np.arange(1000, 1050)]), np.concatenate([pole, blob]))]
    plain = fuse_views(views).ids
    touch = fuse_views(views, keep_touching=True).ids
    assert len(plain) <= n - 5 and plain.max() < n and np.array_equal(touch, ids)
