"""The query's numba kernels against the scipy functions they replace (slow references)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree

from qg_dist.query.knn import kth_neighbour_distance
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
