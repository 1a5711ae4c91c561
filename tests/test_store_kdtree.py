"""The kd-tree that cuts scenes into tiles: leaves <= K, every centre in exactly one leaf, cells right."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qg_dist.store.kdtree import AXIS_INDEX, AXIS_LEAF, KdTree, build_kdtree
from qg_dist.store.order import front_to_back


def _points(seed: int, n: int, grid: int | None) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3)) * np.array([10.0, 3.0, 1.0])
    if grid:  # few distinct values: many ties and duplicates
        p = np.round(p / p.std() * grid) / grid
    return p.astype(np.float32)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 400), k=st.integers(1, 60),
       grid=st.sampled_from([None, None, 1, 3]))
def test_leaves_hold_at_most_k_and_every_centre_is_in_one_cell(seed, n, k, grid):
    pos = _points(seed, n, grid)
    before = pos.copy()
    tree = build_kdtree(pos, k)
    assert np.array_equal(pos, before)  # the input is not reordered
    assert tree.check() is None
    counts = tree.tile_counts
    assert counts.sum() == n and counts.max() <= k and counts.min() >= 1
    owner = tree.route(pos, np.arange(n))
    assert np.array_equal(np.bincount(owner, minlength=tree.n_tiles), counts)
    node = tree.tile_nodes[owner]
    assert np.all(tree.cell_lo[node] <= pos) and np.all(pos <= tree.cell_hi[node])
    # inner nodes: the left child holds coordinate < value, the right >= value
    for i in np.flatnonzero(tree.axis != AXIS_LEAF):
        assert tree.count[tree.left[i]] >= 1 and tree.count[tree.right[i]] >= 1
    if grid is None and n > k:  # median splits: about as many tiles as needed, not more
        assert tree.n_tiles <= 2 ** int(np.ceil(np.log2(n / k)))


def test_identical_centres_split_on_source_index_in_order():
    pos = np.ones((10, 3), np.float32)
    tree = build_kdtree(pos, 3)
    assert tree.tile_counts.max() <= 3 and AXIS_INDEX in tree.axis
    owner = tree.route(pos, np.arange(10))
    order = front_to_back(tree, np.zeros(3))
    rank = np.argsort(order)[owner]
    assert np.all(np.diff(rank) >= 0)  # lower source ids in earlier tiles: the renderer's tie order


def test_widest_axis_median_split_and_tile_numbering():
    pos = _points(0, 1000, None)
    tree = build_kdtree(pos, 100)
    assert tree.axis[0] == 0  # x is the widest
    assert tree.n_tiles == 16 and tree.depth == 4
    assert abs(tree.count[tree.left[0]] - 500) <= 1
    # tiles are numbered depth first, left first: a preorder walk meets them as 0, 1, 2, ...
    seen, stack = [], [0]
    while stack:
        i = stack.pop()
        if tree.axis[i] == AXIS_LEAF:
            seen.append(int(tree.tile[i]))
        else:
            stack += [int(tree.right[i]), int(tree.left[i])]
    assert seen == list(range(tree.n_tiles))


def test_round_trip_through_arrays_and_damage_is_reported():
    tree = build_kdtree(_points(1, 300, None), 40)
    again = KdTree.from_arrays(tree.to_arrays())
    assert again.check() is None and np.array_equal(again.route(_points(2, 50, None), np.arange(50)),
                                                    tree.route(_points(2, 50, None), np.arange(50)))
    bad = tree.to_arrays()
    bad["kd_left"] = bad["kd_left"].copy()
    bad["kd_left"][0] = 0
    assert "range" in KdTree.from_arrays(bad).check() or "tree" in KdTree.from_arrays(bad).check()


def test_bad_arguments():
    with pytest.raises(ValueError):
        build_kdtree(np.zeros((0, 3), np.float32), 4)
    with pytest.raises(ValueError):
        build_kdtree(np.zeros((3, 3), np.float32), 0)
    with pytest.raises(ValueError):
        build_kdtree(np.zeros((3, 2), np.float32), 2)
