"""Reductions of narrow arrays (qg_dist/util/narrow.py) against numpy's own, bit for bit."""

import numpy as np
import pytest

from qg_dist.util.narrow import col_bounds, col_max, col_mean, col_min, col_ptp, row_norm, rows_all


@pytest.mark.parametrize("n", [1, 2, 3, 7, 8, 9, 100, 4097, 100_001])
@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.int64, np.int32])
def test_column_reductions_equal_numpy_to_the_bit(n, dtype):
    rng = np.random.default_rng(n)
    x = (rng.normal(size=(n, 3)) * np.exp(rng.normal(size=(n, 1)) * 4)).astype(dtype)
    for got, want in ((col_min(x), x.min(axis=0)), (col_max(x), x.max(axis=0)), (col_ptp(x), np.ptp(x, axis=0)),
                      (col_mean(x), x.mean(axis=0))):
        assert got.dtype == want.dtype and got.shape == want.shape
        assert np.array_equal(got, want)
    lo, hi = col_bounds(x)
    assert np.array_equal(lo, x.min(axis=0)) and np.array_equal(hi, x.max(axis=0))
    if x.dtype.kind == "f":
        got, want = row_norm(x), np.linalg.norm(x, axis=1)
        assert got.dtype == want.dtype and np.array_equal(got, want)
    b = x > 0
    assert np.array_equal(rows_all(b), np.all(b, axis=1))


def test_narrow_reductions_keep_numpys_nan_and_empty_behaviour_and_other_shapes():
    x = np.array([[1.0, np.nan, 3.0], [0.0, 2.0, -1.0]])
    assert np.array_equal(col_min(x), x.min(axis=0), equal_nan=True)
    assert np.array_equal(row_norm(x), np.linalg.norm(x, axis=1), equal_nan=True)
    assert np.array_equal(col_mean(x), x.mean(axis=0), equal_nan=True)
    with pytest.raises(ValueError):
        col_min(np.zeros((0, 3)))
    assert np.array_equal(col_max(np.arange(5)), np.arange(5).max(axis=0))  # 1-D: numpy's answer
    wide = np.random.default_rng(0).normal(size=(4, 17))
    assert np.array_equal(col_mean(wide), wide.mean(axis=0))
    assert np.array_equal(row_norm(wide), np.linalg.norm(wide, axis=1))
    assert rows_all(np.ones((3, 0), bool)).tolist() == [True, True, True]
    for d in range(1, 8):  # rows numpy sums term by term
        x = np.random.default_rng(d).normal(size=(20_000, d)) * 1e3
        assert np.array_equal(row_norm(x), np.linalg.norm(x, axis=1))
