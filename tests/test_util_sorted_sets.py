"""in_sorted (a galloping search for integer ids, numpy's binary search otherwise) against np.isin, its reference."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qg_dist.util.sorted_sets import in_sorted, in_sorted_reference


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


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-5, 200), max_size=60), st.lists(st.integers(-5, 200), max_size=60),
       st.sampled_from(["sorted", "as drawn", "runs"]), st.sampled_from([np.int64, np.int32, np.int16, np.uint32]))
def test_galloping_membership_equals_isin_in_any_order_and_dtype(values, members, order, dtype):
    # sorted values (each search starts where the last ended), unsorted ones (a fresh search where they
    # drop), runs of repeats, and integer dtypes other than the set's
    v = np.asarray(values, np.int64)
    if np.dtype(dtype).kind == "u":
        v = np.abs(v)
    if order == "sorted":
        v = np.sort(v)
    elif order == "runs":
        v = np.concatenate([np.sort(v), np.sort(v)[::-1], np.repeat(v[:5], 3)])
    v = v.astype(dtype)
    s = np.unique(np.asarray(members, np.int64))
    got = in_sorted(v, s)
    assert got.dtype == bool and got.shape == v.shape
    assert np.array_equal(got, np.isin(v, s))
    assert np.array_equal(got, in_sorted_reference(v, s))


def test_galloping_membership_on_large_sorted_sets_and_past_either_end():
    rng = np.random.default_rng(3)
    s = np.unique(rng.integers(0, 10**6, 700_000))
    for m in (1, 30, 35_000, 2_000_000):  # few values far apart (long gallops) to more values than the set
        v = np.sort(rng.integers(-10, 10**6 + 10, m))
        assert np.array_equal(in_sorted(v, s), np.isin(v, s))
    assert in_sorted(np.array([s[-1] + 1, s[0] - 1, s[0], s[-1]]), s).tolist() == [False, False, True, True]
    floats = np.array([0.5, float(s[0])])  # not integer ids: numpy's search
    assert in_sorted(floats, s).tolist() == [False, True]


from qg_dist.util.sorted_sets import IdTable, sorted_unique, union_sorted  # noqa: E402


@settings(max_examples=150, deadline=None)
@given(st.lists(st.lists(st.integers(0, 80), max_size=30), max_size=6), st.sampled_from([0, 10**12]))
def test_union_sorted_equals_unique_of_the_concatenation(parts, offset):
    # offset 0: ids dense enough for the flag table; 10**12: the merge of sorted runs
    arrays = [np.asarray(p, np.int64) + offset for p in parts]
    want = np.unique(np.concatenate(arrays)) if arrays else np.empty(0, np.int64)
    got = union_sorted(arrays)
    assert got.dtype == np.int64 and np.array_equal(got, want)
    got_sorted_runs = union_sorted([np.unique(a) for a in arrays])
    assert np.array_equal(got_sorted_runs, want)


def test_sorted_unique_returns_a_sorted_set_itself_and_sorts_anything_else():
    a = np.array([1, 4, 9], np.int64)
    assert sorted_unique(a) is a
    assert sorted_unique(np.array([4, 1, 4, 9])).tolist() == [1, 4, 9]
    assert sorted_unique(np.array([2, 2])).tolist() == [2]


@settings(max_examples=150, deadline=None)
@given(st.lists(st.lists(st.integers(0, 60), max_size=20), min_size=1, max_size=5),
       st.lists(st.integers(-3, 70), max_size=40), st.sampled_from([0, 10**10]))
def test_id_table_lookup_equals_a_search_of_each_group(groups, values, offset):
    # disjoint groups: each id goes to the first group that drew it
    owner: dict[int, int] = {}
    for g, ids in enumerate(groups):
        for i in ids:
            owner.setdefault(i, g)
    disjoint = [np.array(sorted({i for i, o in owner.items() if o == g}), np.int64) + offset for g in range(len(groups))]
    v = np.asarray(values, np.int64)
    v = np.where(v >= 0, v + offset, v)
    t = IdTable.of_groups(disjoint)
    assert not (offset and t.dense and t.top >= 0)  # 10**10 ids over a few entries: the sorted array
    want = np.array([owner.get(int(x) - offset, -1) if x >= 0 else -1 for x in v], np.int32)
    assert np.array_equal(t.lookup(v), want)
    flat = IdTable(np.concatenate(disjoint))
    assert np.array_equal(flat.contains(v), want >= 0)


def test_id_table_rejects_overlapping_groups_and_negative_ids():
    with pytest.raises(ValueError, match="overlap"):
        IdTable.of_groups([np.array([1, 2]), np.array([2, 3])])
    with pytest.raises(ValueError, match="non-negative"):
        IdTable(np.array([-1, 2]))
    assert IdTable.of_groups([np.array([5, 5]), np.array([6])]).lookup(np.array([5, 6, 7])).tolist() == [0, 1, -1]


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(0, 300), max_size=40), st.lists(st.integers(-2, 320), max_size=60),
       st.sampled_from([0, 10**11]))
def test_id_table_numbering_gives_the_index_in_the_sorted_array(ids, values, offset):
    s = np.unique(np.asarray(ids, np.int64)) + offset
    v = np.asarray(values, np.int64)
    v = np.where(v >= 0, v + offset, v)
    got = IdTable.numbering(s, expected_lookups=len(v)).lookup(v)
    pos = np.searchsorted(s, v)
    found = (pos < len(s)) & (s[np.minimum(pos, max(len(s) - 1, 0))] == v) if len(s) else np.zeros(len(v), bool)
    assert np.array_equal(got, np.where(found, pos, -1))
    with pytest.raises(ValueError, match="sorted"):
        IdTable.numbering(np.array([3, 1]))


def test_dense_tables_stay_below_their_cap_whatever_the_entries():
    from qg_dist.util.sorted_sets import DENSE_MAX, dense_fits

    assert dense_fits(999_999, 10_000_000)  # a 10^6 scene under 10^2 views: a table
    assert not dense_fits(DENSE_MAX, 10**9)  # a 10^7 store's ids: the sparse path however many entries
    assert not dense_fits(10_000, 100)  # a few ids far apart: the sparse path
