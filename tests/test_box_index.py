"""The grid behind box queries on centres in memory (qg_dist/query/box_index.py) against the full scan."""

import numpy as np
import pytest

from qg_dist.query import positions as positions_mod
from qg_dist.query.box_index import BoxIndex
from qg_dist.query.positions import ArrayPositions, in_box_reference


def _cloud(rng, n, dtype):
    """Uniform points, tight clusters, exact duplicates and points on one plane (equal coordinates)."""
    parts = [rng.uniform(-50, 80, (n // 2, 3)),
             rng.normal(0, 0.05, (n // 4, 3)) + rng.uniform(-40, 40, (1, 3)),
             np.repeat(rng.uniform(-10, 10, (1, 3)), n // 16, axis=0)]
    flat = rng.uniform(-20, 20, (n - sum(len(p) for p in parts), 3))
    flat[:, 2] = 3.0
    return np.ascontiguousarray(rng.permutation(np.concatenate(parts + [flat])), dtype)


def _boxes(rng, pts, count):
    fin = pts[np.isfinite(pts).all(axis=1)].astype(np.float64)
    for _ in range(count):
        c = fin[rng.integers(len(fin))]
        half = rng.choice([0.0, 0.01, 0.5, 5.0, 40.0]) * rng.uniform(0.2, 1.0, 3)
        yield c - half, c + half
    yield fin.min(axis=0), fin.max(axis=0)  # the whole cloud: the scan answers
    yield fin.min(axis=0) - 100, fin.min(axis=0) - 50  # misses everything below
    yield fin.max(axis=0) + 1, fin.max(axis=0) + 2  # and above
    yield np.array([1.0, 1, 1]), np.array([0.0, 2, 2])  # inverted on one axis
    p = fin[0]
    yield p, p  # a box that is one point: exactly the equal centres
    yield np.array([p[0], p[1], -np.inf]), np.array([p[0] + 1, p[1] + 1, np.inf])  # not finite: the scan
    yield np.array([np.nan, 0, 0]), np.array([1.0, 1, 1])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_box_index_equals_the_scan(dtype):
    rng = np.random.default_rng(3)
    pts = _cloud(rng, 20000, dtype)
    pts[rng.integers(len(pts), size=40)] = np.nan  # non-finite centres are in no box
    pts[rng.integers(len(pts), size=10), 1] = np.inf
    index = BoxIndex(pts)
    assert index.n_cells <= len(pts) / 16 + 64
    used = 0
    for lo, hi in _boxes(rng, pts, 200):
        want = in_box_reference(pts, lo, hi)
        got = index.in_box(np.asarray(lo, np.float64), np.asarray(hi, np.float64))
        if got is None:  # the scan's turn: a box meeting most cells, or not finite
            continue
        used += 1
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, want)
    assert used >= 195  # the grid answered nearly every box; the test is not of the scan


def test_array_positions_use_the_grid_from_index_min(monkeypatch):
    rng = np.random.default_rng(4)
    pts = _cloud(rng, 5000, np.float32)
    monkeypatch.setattr(positions_mod, "INDEX_MIN", 1000)
    src = ArrayPositions(pts)
    for lo, hi in _boxes(rng, pts, 50):
        np.testing.assert_array_equal(src.in_box(lo, hi), in_box_reference(pts, lo, hi))
        ids, p = src.in_box_positions(lo, hi)
        np.testing.assert_array_equal(p, pts[ids])
    assert src.box_index() is not None and src.box_index() is src.box_index()  # built once, kept
    monkeypatch.setattr(positions_mod, "INDEX_MIN", 10**9)
    assert ArrayPositions(pts).box_index() is None  # small scenes scan


def test_box_index_edge_cases(monkeypatch):
    monkeypatch.setattr(positions_mod, "INDEX_MIN", 1)
    one = np.array([[1.0, 2.0, 3.0]], np.float32)
    assert ArrayPositions(one).in_box([1.0, 2, 3], [1.0, 2, 3]).tolist() == [0]
    assert ArrayPositions(one).in_box([1.1, 2, 3], [2.0, 3, 4]).tolist() == []
    assert ArrayPositions(np.zeros((0, 3), np.float64)).in_box(0.0, 1.0).tolist() == []
    nan = np.full((3, 3), np.nan, np.float32)
    assert BoxIndex(nan).in_box(np.zeros(3), np.ones(3)).tolist() == []  # no finite centre: in no box
    assert ArrayPositions(nan).in_box(-np.inf, np.inf).tolist() == []
    with pytest.raises(ValueError):
        BoxIndex(np.zeros((4, 2), np.float32))
    huge = np.array([[-1e308, 0, 0], [1e308, 0, 0], [5.0, 0, 0]])  # an extent past float64's range: the scan
    assert BoxIndex(huge).in_box(np.array([4.0, -1, -1]), np.array([6.0, 1, 1])) is None
    assert ArrayPositions(huge).in_box([4.0, -1, -1], [6.0, 1, 1]).tolist() == [2]


def test_finite_bounds_kernel_equals_numpy():
    from qg_dist.query.box_index import _finite_bounds

    rng = np.random.default_rng(5)
    pts = rng.normal(0, 10, (3000, 3)).astype(np.float32)
    pts[rng.integers(3000, size=30), rng.integers(3, size=30)] = np.nan
    pts[rng.integers(3000, size=5), 0] = -np.inf
    ok = np.isfinite(pts).all(axis=1)
    n, lo, hi = _finite_bounds(pts)
    assert n == ok.sum()
    np.testing.assert_array_equal(lo, pts[ok].min(axis=0).astype(np.float64))
    np.testing.assert_array_equal(hi, pts[ok].max(axis=0).astype(np.float64))
