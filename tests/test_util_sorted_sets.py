"""in_sorted (binary search) against np.isin, its reference."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from qg_dist.util.sorted_sets import in_sorted


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-5, 60), max_size=40), st.lists(st.integers(-5, 60), max_size=40))
def test_in_sorted_equals_isin(values, members):
    v = np.asarray(values, np.int64)
    s = np.unique(np.asarray(members, np.int64))
    got = in_sorted(v, s)
    assert got.dtype == bool and got.shape == v.shape
    assert np.array_equal(got, np.isin(v, s))


def test_in_sorted_on_large_sets():
    rng = np.random.default_rng(0)
    s = np.unique(rng.integers(0, 10**7, 200_000))
    v = rng.integers(0, 10**7, 5_000)
    assert np.array_equal(in_sorted(v, s), np.isin(v, s))
