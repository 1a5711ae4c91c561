"""The query's numba kernels against the scipy functions they replace (slow references)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree

from qg_dist.query.knn import kth_neighbour_distance, nearest_within
from qg_dist.query.voxels import dilate, fill_holes


def _clouds(rng):
    yield "uniform", rng.random((3000, 3)) * [10, 5, 2]
    # points on surfaces (what lifted candidates look like): a sphere shell and a flat plane, plus clumps
    v = rng.normal(size=(2500, 3))
    yield "shell", 3.0 * v / np.linalg.norm(v, axis=1, keepdims=True)
    yield "plane", np.c_[rng.random((2000, 2)) * 50, np.zeros(2000)]
    yield "clumps", np.concatenate([c + 0.01 * rng.normal(size=(400, 3)) for c in rng.random((6, 3)) * 100])
    yield "repeats", np.repeat(rng.random((50, 3)), 7, axis=0)


@pytest.mark.parametrize("k", [0, 1, 8])
def test_kth_neighbour_distance_equals_ckdtree(k):
    rng = np.random.default_rng(k)
    for name, pts in _clouds(rng):
        # queries: the points themselves (as knn_scale asks) and points elsewhere, some outside the box
        q = np.concatenate([pts[rng.choice(len(pts), 300, replace=False)],
                            pts.min(0) - 1 + rng.random((100, 3)) * (np.ptp(pts, 0) + 2)])
        got = kth_neighbour_distance(pts, q, k)
        want = cKDTree(pts).query(q, k=k + 1)[0]
        want = want[:, k] if want.ndim == 2 else want
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("k", [0, 8])
def test_kth_neighbour_distance_with_the_pilot_grid_equals_ckdtree(k):
    """Enough points and queries for the pilot that re-grids at the k-th distance (surfaces in a large box:
    a facade, a roof and a far clump, as a building's candidates), and queries in random order."""
    from qg_dist.query import knn

    rng = np.random.default_rng(10 + k)
    facade = np.c_[rng.random(9000) * 20, np.zeros(9000), rng.random(9000) * 30]
    roof = np.c_[rng.random(6000) * 20, rng.random(6000) * 15, np.full(6000, 30.0)]
    clump = 200 + 0.05 * rng.normal(size=(500, 3))
    pts = np.concatenate([facade, roof, clump])
    assert len(pts) >= knn.PILOT_MIN
    q = np.concatenate([pts[rng.choice(len(pts), 4000, replace=False)], rng.random((500, 3)) * 220 - 10])
    got = kth_neighbour_distance(pts, q, k)
    want = cKDTree(pts).query(q, k=k + 1)[0]
    want = want[:, k] if want.ndim == 2 else want
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_nearest_within_equals_the_unbounded_search(seed):
    """The bounded search (phase 1's join) gives the unbounded nearest distance wherever it is <= radius and
    inf elsewhere, bit for bit, for queries near, far (across a city) and exactly at the radius."""
    rng = np.random.default_rng(seed)
    for name, pts in _clouds(rng):
        span = np.ptp(pts, 0) + 1
        far = pts.max(0) + span * (1 + 5 * rng.random((200, 3)))  # beyond the box, as other clusters are
        near = pts[rng.choice(len(pts), 300)] + 0.05 * span * rng.normal(size=(300, 3))
        q = np.concatenate([near, far, pts[:20]])
        full = kth_neighbour_distance(pts, q, 0)
        for radius in (0.0, float(np.quantile(full, 0.3)), float(np.quantile(full, 0.7)), float(full.max()),
                       float(full[5])):  # full[5]: a query exactly at the radius
            got = nearest_within(pts, q, radius)
            want = np.where(full <= radius, full, np.inf)
            np.testing.assert_array_equal(got, want, err_msg=f"{name} radius {radius}")
        assert np.isinf(nearest_within(pts, far, 0.01 * float(span.min()))).all()
    with pytest.raises(ValueError):
        nearest_within(pts, pts, -1.0)


def test_kth_neighbour_distance_edges():
    pts = np.random.default_rng(0).random((5, 3))
    assert np.all(np.isinf(kth_neighbour_distance(pts, pts, 5)))  # fewer than k + 1 points
    assert kth_neighbour_distance(pts, np.zeros((0, 3)), 1).shape == (0,)
    np.testing.assert_allclose(kth_neighbour_distance(pts, pts, 0), 0.0)
    with pytest.raises(ValueError):
        kth_neighbour_distance(pts, pts, -1)


@pytest.mark.parametrize("seed", range(4))
def test_dilate_and_fill_holes_equal_scipy(seed):
    rng = np.random.default_rng(seed)
    g = rng.random((17, 13, 11)) < 0.08 * (seed + 1)
    # a closed box shell with a hole inside, touching nothing else
    g[3:9, 3:9, 3:9] = True
    g[4:8, 4:8, 4:8] = False
    for it in (0, 1, 2):
        np.testing.assert_array_equal(dilate(g, it), ndimage.binary_dilation(g, iterations=it) if it else g)
    np.testing.assert_array_equal(fill_holes(g), ndimage.binary_fill_holes(g))
    assert fill_holes(g)[5, 5, 5]
    np.testing.assert_array_equal(fill_holes(np.zeros((0, 4, 4), bool)), np.zeros((0, 4, 4), bool))


@pytest.mark.parametrize("n, top", [(0, 5), (1, 5), (3000, 100), (3000, 10**6), (4096, 4096)])
def test_unique_inverse_equals_np_unique(n, top):
    from qg_dist.query.views import unique_inverse

    flat = np.random.default_rng(n + top).integers(-1, top, n)  # -1: pixels no Gaussian won
    ids, valid, inv = unique_inverse(flat)
    want_valid = np.flatnonzero(flat >= 0)
    want_ids, want_inv = np.unique(flat[want_valid], return_inverse=True)
    np.testing.assert_array_equal(valid, want_valid)
    np.testing.assert_array_equal(ids, want_ids)
    np.testing.assert_array_equal(inv, want_inv.ravel())
    assert ids.dtype == inv.dtype == np.int64


# -- the reducer's set and projection kernels against their numpy references ---------------------------------

def _views_of(rng, n_views, ids, pts, *, size=(48, 64)):
    from qg_dist.cameras.model import Camera
    from qg_dist.query.consistency import project_pixels, view_mask

    views = []
    for k in range(n_views):
        eye = rng.normal(0, 1, 3)
        eye = 6 * eye / np.linalg.norm(eye)
        cam = Camera.look_at(f"v{k}", eye, (0, 0, 0), width=size[1], height=size[0], fov_x_deg=50 + 10 * k)
        i, j, ok = project_pixels(pts[: len(pts) // 2], cam)
        mask = np.zeros(size, bool)
        mask[j[ok], i[ok]] = True
        mask[rng.integers(0, size[0]), :] = True  # a stray row: pixels of other things
        inside = np.unique(rng.choice(ids, len(ids) // 3))
        visible = np.unique(rng.choice(ids, int(len(ids) * rng.uniform(0.2, 0.9))))
        depth = None
        if k % 2:  # every other view with a winner depth: the occlusion test (some pixels show nothing)
            depth = rng.uniform(2.0, 10.0, size).astype(np.float16)
            depth[rng.random(size) < 0.1] = np.inf
        views.append(view_mask(cam, mask, int(k % 3), float(rng.uniform(0, 1)), inside, visible, depth=depth,
                               margin=float(rng.choice([0.0, 0.01, 0.2]))))
    return views


def test_half_precision_decode_equals_numpy_on_every_bit_pattern():
    import numba as nb

    from qg_dist.query.consistency import _half

    @nb.njit
    def decode(bits):
        out = np.empty(bits.shape[0])
        for i in range(bits.shape[0]):
            out[i] = _half(bits[i])
        return out

    bits = np.arange(1 << 16, dtype=np.uint16)
    np.testing.assert_array_equal(decode(bits), bits.view(np.float16).astype(np.float64))


def test_consistency_kernels_equal_the_numpy_reference():
    from qg_dist.query.consistency import consistency, consistency_reference

    rng = np.random.default_rng(5)
    occluded = 0
    for trial in range(6):
        n = int(rng.integers(1, 400))
        ids = np.unique(rng.integers(0, 5 * n, n))
        pts = rng.normal(0, 1.5, (len(ids), 3))
        pts[rng.random(len(ids)) < 0.05] = np.nan  # a NaN centre votes nowhere
        pts[rng.random(len(ids)) < 0.05] *= 20  # far out: behind cameras or out of frame
        views = _views_of(rng, int(rng.integers(1, 7)), np.arange(5 * n), pts)
        for p in (pts, pts.astype(np.float32)):
            for occ in (False, True):
                np.testing.assert_array_equal(consistency(ids, p, views, occlusion=occ),
                                              consistency_reference(ids, p, views, occlusion=occ))
        blind = [dataclasses.replace(vm, depth=None) for vm in views]
        np.testing.assert_array_equal(consistency(ids, pts, views), consistency(ids, pts, blind, occlusion=True))
        occluded += int(np.sum(consistency(ids, pts, views, occlusion=True) != consistency(ids, pts, views)))
    assert occluded > 0  # the depth test dropped out votes in some trials
    assert consistency(np.zeros(0, np.int64), np.zeros((0, 3)), views).shape == (0,)
    assert np.isnan(consistency(ids[:3], pts[:3], [])).all()


def test_covering_many_equals_covering_each_core():
    from qg_dist.query.consistency import covering, covering_many

    rng = np.random.default_rng(6)
    ids = np.arange(3000)
    views = _views_of(rng, 8, ids, rng.normal(0, 1, (3000, 3)))
    perm = rng.permutation(ids)
    cores = [np.sort(perm[a:b]) for a, b in ((0, 5), (5, 400), (400, 1800), (1800, 1801))]
    want = [[vm.camera.name for vm in covering(views, c)] for c in cores]
    assert [[vm.camera.name for vm in vs] for vs in covering_many(views, cores)] == want
    overlapping = [cores[1], np.union1d(cores[1][:50], cores[2])]  # shared ids: one core at a time
    want = [[vm.camera.name for vm in covering(views, c)] for c in overlapping]
    assert [[vm.camera.name for vm in vs] for vs in covering_many(views, overlapping)] == want


def test_in_box_kernel_equals_the_numpy_reference():
    from qg_dist.query.positions import ArrayPositions, in_box_reference

    rng = np.random.default_rng(7)
    pts = rng.integers(-4, 5, (5000, 3)).astype(np.float32) / 2  # many centres exactly on the box's faces
    pts[::97] = np.nan
    src = ArrayPositions(pts)
    for lo, hi in [((-1, -1, -1), (1, 1, 1)), ((0, -2, 0.5), (0.5, 2, 0.5)), ((3, 3, 3), (-3, -3, -3))]:
        got = src.in_box(np.array(lo), np.array(hi))
        np.testing.assert_array_equal(got, in_box_reference(pts, lo, hi))
        ids, p = src.in_box_positions(lo, hi)
        np.testing.assert_array_equal(p, pts[got])
    np.testing.assert_array_equal(ArrayPositions(pts.astype(np.float64)).in_box((-1, -1, -1), (1, 1, 1)),
                                  in_box_reference(pts, (-1, -1, -1), (1, 1, 1)))


def _vote_parts(seed: int, views: int, top: int, per_view: int, scale: float) -> list:
    from qg_dist.query.lift import Votes

    rng = np.random.default_rng(seed)
    parts = []
    for _ in range(views):
        ids = np.unique(rng.integers(0, top, per_view))
        parts.append(Votes(ids, rng.integers(0, 9, len(ids)), rng.random(len(ids)) * scale))
    return parts


def test_merge_votes_dense_and_sorted_paths_agree():
    from qg_dist.query.lift import Votes, merge_votes

    parts = _vote_parts(8, 5, 300, 120, 7.0)
    dense = merge_votes(parts)  # ids below 300 over ~500 entries: the dense accumulators
    far = merge_votes([Votes(p.ids + 10**12, p.inside, p.outside) for p in parts])  # the sort
    np.testing.assert_array_equal(dense.ids + 10**12, far.ids)
    np.testing.assert_array_equal(dense.inside, far.inside)
    np.testing.assert_array_equal(dense.outside, far.outside)  # the same sums, the same order: bit for bit
    ids = np.concatenate([p.ids for p in parts])
    np.testing.assert_array_equal(dense.ids, np.unique(ids))


def test_fusion_flag_table_and_sorted_set_give_the_same_result():
    from qg_dist.query.fusion import fuse_views

    rng = np.random.default_rng(9)
    pos = rng.normal(0, 1, (2000, 3))
    pos[1500:] += 30  # outliers some views bring
    views = []
    for _ in range(10):
        ids = np.unique(np.concatenate([rng.choice(1500, 300), rng.choice(np.arange(1500, 2000), 20)]))
        views.append(ids)
    a = fuse_views([(v, pos[v]) for v in views])
    b = fuse_views([(v + 10**12, pos[v]) for v in views])  # ids too sparse for a table
    np.testing.assert_array_equal(a.ids + 10**12, b.ids)
    assert a.kept_per_view == b.kept_per_view and len(a.ids) < 2000


def test_float32_mean_distance_is_within_its_rounding_bound_of_float64():
    from qg_dist.query.mean_distance import VoxelSummary, _weighted_mean_dist

    rng = np.random.default_rng(10)
    for offset in (0.0, 1e4):  # far from the origin too: the kernel works relative to the summary's voxel
        f = rng.normal(0, 30, (20000, 3)) + offset
        p = rng.normal(0, 60, (500, 3)) + offset
        s = VoxelSummary.for_points(f)
        s.add(f)
        got = s.estimate(p)
        want = _weighted_mean_dist(p, s.centres(), s.counts / s.n)  # the same voxels in float64
        assert 0 < s.rounding < 1e-3 * np.median(want)
        assert np.abs(got - want).max() <= s.rounding


def test_boundary_band_on_the_mask_box_equals_the_band_on_the_whole_frame():
    from qg_dist.query.lift import boundary_band

    rng = np.random.default_rng(11)
    for trial in range(20):
        m = np.zeros((int(rng.integers(5, 40)), int(rng.integers(5, 40))), bool)
        r, c = int(rng.integers(0, m.shape[0])), int(rng.integers(0, m.shape[1]))
        m[r: r + int(rng.integers(1, 6)), c: c + int(rng.integers(1, 6))] = True  # near the edges too
        band = int(rng.integers(1, 5))
        want = ndimage.binary_dilation(m, np.ones((2 * band + 1,) * 2, bool)) & ~m  # Chebyshev band
        np.testing.assert_array_equal(boundary_band(m, band), want)


def test_reducer_kernels_edge_inputs():
    from qg_dist.cameras.model import Camera
    from qg_dist.query.consistency import consistency, view_mask
    from qg_dist.query.lift import Votes, boundary_band, merge_votes
    from qg_dist.query.positions import ArrayPositions

    # unsorted votes take the sort, and give what np.unique gives
    m = merge_votes([Votes(np.array([9, 2]), np.array([1, 2]), np.array([0.5, 1.0])),
                     Votes(np.array([1, 9]), np.array([3, 4]), np.array([2.0, 0.0]))])
    assert m.ids.tolist() == [1, 2, 9] and m.inside.tolist() == [3, 2, 5] and m.outside.tolist() == [2.0, 1.0, 0.5]
    # a mask that is not the camera's size is refused, not voted on outside its frame
    cam = Camera.look_at("c", (0, -6, 0), (0, 0, 0), width=64, height=48, fov_x_deg=60)
    vm = view_mask(cam, np.ones((40, 64), bool), 1, 1.0, np.arange(3), np.arange(3))
    with pytest.raises(ValueError, match="not the camera"):
        consistency(np.arange(3), np.zeros((3, 3)), [vm])
    # a band given as a float, box bounds given as scalars
    mask = np.zeros((9, 9), bool)
    mask[4, 4] = True
    assert boundary_band(mask, 2.0).sum() == 24
    pts = np.array([[0.0, 0, 0], [2, 0, 0], [0.5, 0.5, 0.5]], np.float32)
    assert ArrayPositions(pts).in_box(0.0, 1.0).tolist() == [0, 2]
    assert ArrayPositions(pts.astype(np.float16)).in_box(0.0, 1.0).tolist() == [0, 2]


def test_boundary_band_kernel_equals_its_reference_on_random_masks():
    from qg_dist.query.lift import boundary_band, boundary_band_reference

    rng = np.random.default_rng(12)
    for trial in range(30):
        m = rng.random((int(rng.integers(1, 50)), int(rng.integers(1, 50)))) < rng.uniform(0.001, 0.3)
        band = int(rng.integers(1, 9))  # bands wider than the frame too
        np.testing.assert_array_equal(boundary_band(m, band), boundary_band_reference(m, band))
    for shape in ((540, 960), (1, 300), (300, 1)):  # a view-sized mask (the column pass over whole rows), lines
        m = rng.random(shape) < 0.002
        for band in (1, 6, 40):
            np.testing.assert_array_equal(boundary_band(m, band), boundary_band_reference(m, band))


def test_negative_weight_by_fitted_squares_equals_step_by_step_erosion():
    from qg_dist.query.lift import negative_weight, negative_weight_reference

    rng = np.random.default_rng(5)
    for trial in range(400):
        h, w = int(rng.integers(1, 60)), int(rng.integers(1, 60))
        kind = trial % 4
        if kind == 0:  # noise of any density
            m = rng.random((h, w)) < rng.random()
        elif kind == 1:  # a rectangle (thick, thin, a line, a pixel), touching the frame or not
            m = np.zeros((h, w), bool)
            a, b = sorted(rng.integers(0, h, 2))
            c, d = sorted(rng.integers(0, w, 2))
            m[a:b + 1, c:d + 1] = True
        elif kind == 2:  # a disc
            yy, xx = np.mgrid[:h, :w]
            m = (yy - rng.uniform(0, h)) ** 2 + (xx - rng.uniform(0, w)) ** 2 < rng.uniform(0, 35) ** 2
        else:  # full but for a few holes
            m = np.ones((h, w), bool)
            m[rng.integers(0, h, 4), rng.integers(0, w, 4)] = False
        band = int(rng.integers(0, 16))
        sub = m[1:, 1:] if trial % 3 == 0 else m  # crops of a larger mask are not contiguous
        assert negative_weight(sub, band) == negative_weight_reference(sub, band), (trial, band)
    solid = np.zeros((540, 960), bool)
    solid[50:500, 100:900] = True
    assert negative_weight(solid, 6) == negative_weight_reference(solid, 6) == 1.0


def test_seen_merge_equals_binary_search_and_unsorted_ids_score_alike():
    from qg_dist.cameras.model import Camera
    from qg_dist.query.consistency import _seen, consistency, consistency_reference, view_mask
    from qg_dist.util.sorted_sets import in_sorted

    rng = np.random.default_rng(13)
    for n, m in [(1, 1), (10, 10**5), (10**4, 50), (20000, 20000), (9000, 0)]:
        ids = np.unique(rng.integers(0, 40000, n))
        vis = np.unique(rng.integers(0, 40000, m)) if m else np.zeros(0, np.int64)
        np.testing.assert_array_equal(_seen(ids, vis), in_sorted(ids, vis))
    cam = Camera.look_at("c", (0, -6, 1), (0, 0, 0), width=64, height=48, fov_x_deg=60)
    mask = np.zeros((48, 64), bool)
    mask[10:30, 20:40] = True
    pts = rng.normal(size=(500, 3))
    ids = rng.permutation(np.arange(1000, 1500))  # not sorted: scored in order, given back in theirs
    vm = view_mask(cam, mask, 2, 0.5, np.arange(1000, 1200), np.arange(1000, 1500, 2))
    np.testing.assert_array_equal(consistency(ids, pts, [vm]), consistency_reference(ids, pts, [vm]))


def test_dense_vote_sums_add_each_id_in_view_order():
    from qg_dist.query.lift import merge_votes

    parts = _vote_parts(14, 12, 3000, 800, 3.0)
    got = merge_votes(parts)
    want_in, want_out = {}, {}
    for p in parts:  # the plain accumulation, each id's terms in view order
        for i, a, b in zip(p.ids.tolist(), p.inside.tolist(), p.outside.tolist()):
            want_in[i] = want_in.get(i, 0) + a
            want_out[i] = want_out.get(i, 0.0) + b
    keys = sorted(want_in)
    assert got.ids.tolist() == keys and got.inside.tolist() == [want_in[k] for k in keys]
    assert got.outside.tolist() == [want_out[k] for k in keys]  # bit for bit


def test_knn_buckets_and_radix_argsort_equal_their_references():
    from qg_dist.query.knn import _bucket, bucket_reference
    from qg_dist.util.radix import stable_argsort

    rng = np.random.default_rng(15)
    for n, top in [(5, 3), (5000, 2), (30000, 10**6), (20000, 2**43), (9000, 2**50)]:
        k = rng.integers(0, top, n)
        np.testing.assert_array_equal(stable_argsort(k), np.argsort(k, kind="stable"))
    for n in (1, 300, 40000):
        pts = rng.normal(size=(n, 3)) * [50, 20, 2]
        lo, ext = pts.min(0), np.maximum(np.ptp(pts, 0), 1e-9)
        h = float(np.cbrt(np.prod(ext) * 4 / n))
        dims = (np.floor(ext / h) + 1).astype(np.int64)
        for a, b in zip(_bucket(pts, lo, h, dims), bucket_reference(pts, lo, h, dims)):
            np.testing.assert_array_equal(a, b)


def test_array_positions_take_equals_numpy_indexing():
    from qg_dist.query.positions import ArrayPositions

    rng = np.random.default_rng(16)
    a = rng.random((50000, 3)).astype(np.float32)
    src = ArrayPositions(a)
    ids = rng.integers(0, 50000, 6000)
    np.testing.assert_array_equal(src.take(ids), a[ids])
    np.testing.assert_array_equal(src.take(-np.arange(1, 5001)), a[-np.arange(1, 5001)])  # numpy's wrap
    with pytest.raises(IndexError):
        src.take(np.full(5000, 50000))


def test_bracketed_fusion_equals_estimating_every_candidate():
    from qg_dist.query.fusion import fuse_views
    from qg_dist.query.mean_distance import VoxelSummary

    rng = np.random.default_rng(17)
    for trial in range(6):
        n = 60000
        pos = np.concatenate([rng.normal(size=(n // 2, 3)) * rng.uniform(0.5, 30, 3),
                              rng.normal(size=(n // 2, 3)) * rng.uniform(0.5, 30, 3) + rng.uniform(-200, 200, 3)])
        views = []
        for v in range(8):  # overlapping views, some reaching far: the cap and the median's band both occur
            ids = np.unique(rng.integers(0, n if v % 3 else n // 2, int(rng.integers(2500, 9000))))
            views.append((ids, pos[ids]))
        eta = float(rng.choice([0.6, 1.0, 1.5]))
        a = fuse_views(views, eta=eta, decide="bracket")
        b = fuse_views(views, eta=eta, decide="estimate")
        np.testing.assert_array_equal(a.ids, b.ids)
        assert a.kept_per_view == b.kept_per_view
        assert a.distance_bound >= b.distance_bound * (1 - 1e-9)
    # the brackets hold the estimate, row by row
    f = rng.normal(size=(30000, 3)) * [40, 10, 3]
    s = VoxelSummary.for_points(f)
    s.add(f)
    p = rng.normal(size=(5000, 3)) * 80
    lo, hi = s.bounds(p)
    d = s.estimate(p)
    assert (lo <= d).all() and (d <= hi).all()
    with pytest.raises(ValueError, match="decide"):
        fuse_views(views, decide="guess")


def test_group_by_key_and_views_seen_equal_their_references():
    from qg_dist.query.cluster import _views_seen, _views_seen_reference
    from qg_dist.util.radix import group_by_key, group_by_key_reference

    rng = np.random.default_rng(16)
    for n, k in [(0, 3), (1, 1), (50, 4), (40000, 11), (30000, 1)]:
        keys = rng.integers(-1, k, n)
        values = rng.permutation(10**6)[:n]
        got, want = group_by_key(keys, values, k), group_by_key_reference(keys, values, k)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        assert got[1][-1] == (keys >= 0).sum() and got[0].dtype == values.dtype
    with pytest.raises(ValueError, match="not below k"):
        group_by_key(np.array([0, 3]), np.array([5, 6]), 3)
    for n, c in [(1, 1), (300, 7), (20000, 40)]:
        labels = rng.integers(-1, c, n)
        hits = [np.unique(rng.integers(0, n, rng.integers(0, n + 1))) for _ in range(9)] + [np.zeros(0, np.int64)]
        np.testing.assert_array_equal(_views_seen(labels, hits), _views_seen_reference(labels, hits))
    assert len(_views_seen(np.full(5, -1), [np.arange(5)])) == 0
