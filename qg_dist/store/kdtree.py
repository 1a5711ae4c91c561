"""The kd-tree that cuts a scene into tiles: split on Gaussian centres until every leaf holds <= K.

Split rule (node with n > K centres): the value on an axis is the median coordinate ``v`` (the
(n // 2)-th smallest); the left child takes ``coordinate < v``, the right ``>= v``. When no centre is below
the median (many equal to the minimum), ``v`` becomes the smallest value above the minimum. The axis:
without ``extents``, the widest extent of the node's centres; with ``extents`` (the half widths of each
Gaussian's 3-sigma box), among the axes at least ``CANDIDATE_RATIO`` as wide as the widest, the one whose
median plane cuts the fewest boxes (ties: the wider). That keeps a thin layer such as a city's ground from
being sliced through its thickness, where every splat would straddle the wall. When all centres of a node
coincide, the node splits on the *source index* instead (axis 3, left: ``index < v``), so the bound
``<= K`` holds for any input. Both children are never empty.

Cells are half-spaces intersected down the tree; they tile all of space (the root cell recorded in
``cell_lo/hi`` is the bounding box of the centres, but routing sends any point somewhere). Leaves are
numbered as tiles in depth-first, left-first order.

A tree can be built in pieces: ``build_kdtree(..., cell=...)`` builds the subtree of one cell, and
``graft`` hangs subtrees under the leaves of a top tree (the out-of-core import chooses the top on a
sample and builds each part exactly, :mod:`qg_dist.store.partition`).

Notes: ``build_kdtree`` partitions a copy of the centres in place (or the caller's buffers with
``overwrite=True``): memory 12 bytes (positions) + 12 (extents, when given) + 4 or 8 bytes (index) per
Gaussian, time O(N log(N / K)) (x3 with extents: every candidate axis is tried). ``route`` and
``route_boxes`` are compiled loops, O(n depth) per block (``route_reference`` / ``route_boxes_reference``
state the same rules in vectorised numpy, and the tests compare them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

AXIS_LEAF = -1
AXIS_INDEX = 3
CANDIDATE_RATIO = 0.25  # axes narrower than this share of the widest are not tried


@dataclass
class KdTree:
    axis: np.ndarray  # [M] int8: 0/1/2 split on x/y/z, 3 on source index, -1 leaf
    value: np.ndarray  # [M] float64: left child holds coordinate < value
    left: np.ndarray  # [M] int32, -1 at leaves
    right: np.ndarray  # [M] int32, -1 at leaves
    tile: np.ndarray  # [M] int32: tile id of a leaf, -1 at inner nodes
    count: np.ndarray  # [M] int64: Gaussians under the node
    cell_lo: np.ndarray  # [M, 3] float64
    cell_hi: np.ndarray  # [M, 3] float64

    @property
    def n_nodes(self) -> int:
        return int(self.axis.shape[0])

    @property
    def n_tiles(self) -> int:
        return int(np.count_nonzero(self.axis == AXIS_LEAF))

    @property
    def tile_nodes(self) -> np.ndarray:  # [T] int32: node of each tile
        leaves = np.flatnonzero(self.axis == AXIS_LEAF)
        out = np.empty(len(leaves), np.int32)
        out[self.tile[leaves]] = leaves
        return out

    @property
    def tile_counts(self) -> np.ndarray:  # [T] int64
        return self.count[self.tile_nodes]

    @property
    def depth(self) -> int:
        d = np.zeros(self.n_nodes, np.int64)
        for i in range(self.n_nodes):  # preorder: parents come before children
            if self.axis[i] != AXIS_LEAF:
                d[self.left[i]] = d[self.right[i]] = d[i] + 1
        return int(d.max()) if self.n_nodes else 0

    def route(self, positions: np.ndarray, index: np.ndarray) -> np.ndarray:
        """Tile id [n] int32 of each point ``positions`` [n, 3] with source indices ``index`` [n]
        (compiled; ``route_reference`` is the vectorised numpy statement of the same rule)."""
        positions = np.ascontiguousarray(positions)
        if positions.dtype not in (np.float32, np.float64):
            positions = positions.astype(np.float64)
        index = np.ascontiguousarray(index, np.int64)
        out = np.empty(positions.shape[0], np.int32)
        _route_kernel(self.axis, self.value, self.left, self.right, self.tile, positions, index, out)
        return out

    def route_boxes(self, lo: np.ndarray, hi: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every (row, tile) pair where the box [lo, hi] of row i (world, [n, 3] each) touches the tile's cell
        (same half-open rule as ``route``: a zero-size box gives exactly ``route``'s tile). Pairs come
        sorted by row (compiled; ``route_boxes_reference`` is the numpy statement of the same rule)."""
        lo = np.ascontiguousarray(lo, np.float64)
        hi = np.ascontiguousarray(hi, np.float64)
        index = np.ascontiguousarray(index, np.int64)
        counts = np.empty(lo.shape[0], np.int64)
        stack = np.empty(self.n_nodes + 1, np.int32)
        _route_boxes_kernel(self.axis, self.value, self.left, self.right, self.tile, lo, hi, index, stack, counts,
                            np.empty(0, np.int64), np.empty(0, np.int32))
        rows = np.repeat(np.arange(lo.shape[0], dtype=np.int64), counts)
        tiles = np.empty(rows.shape[0], np.int32)
        _route_boxes_kernel(self.axis, self.value, self.left, self.right, self.tile, lo, hi, index, stack, counts,
                            rows, tiles)
        return rows, tiles

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "kd_axis": self.axis, "kd_value": self.value, "kd_left": self.left, "kd_right": self.right,
            "kd_tile": self.tile, "kd_count": self.count, "kd_cell_lo": self.cell_lo, "kd_cell_hi": self.cell_hi,
        }

    @staticmethod
    def from_arrays(a: dict[str, np.ndarray]) -> "KdTree":
        return KdTree(
            np.asarray(a["kd_axis"], np.int8), np.asarray(a["kd_value"], np.float64),
            np.asarray(a["kd_left"], np.int32), np.asarray(a["kd_right"], np.int32),
            np.asarray(a["kd_tile"], np.int32), np.asarray(a["kd_count"], np.int64),
            np.asarray(a["kd_cell_lo"], np.float64), np.asarray(a["kd_cell_hi"], np.float64),
        )

    def check(self) -> str | None:
        """None when the arrays form a valid tree, else what is wrong (for reading untrusted stores)."""
        m = self.n_nodes
        if m == 0:
            return "empty kd-tree"
        for name in ("value", "left", "right", "tile", "count"):
            if getattr(self, name).shape != (m,):
                return f"kd_{name} has shape {getattr(self, name).shape}, expected ({m},)"
        if self.cell_lo.shape != (m, 3) or self.cell_hi.shape != (m, 3):
            return "kd cell bounds have the wrong shape"
        seen = np.zeros(m, np.int64)
        leaf = self.axis == AXIS_LEAF
        inner = ~leaf
        if np.any((self.axis < -1) | (self.axis > 3)):
            return "kd_axis out of range"
        kids = np.concatenate([self.left[inner], self.right[inner]])
        if np.any((kids <= 0) | (kids >= m)):
            return "kd child ids out of range"
        np.add.at(seen, kids, 1)
        if seen[0] != 0 or np.any(seen[1:] != 1):
            return "kd children do not form a tree"
        tiles = self.tile[leaf]
        if sorted(tiles.tolist()) != list(range(int(leaf.sum()))) or np.any(self.tile[inner] != -1):
            return "kd_tile does not number the leaves 0..T-1"
        if np.any(self.count[inner] != self.count[self.left[inner]] + self.count[self.right[inner]]):
            return "kd_count of a node is not the sum of its children"
        return None


def route_reference(tree: KdTree, positions: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``KdTree.route`` in vectorised numpy, one tree level at a time (the reference the kernel is tested against)."""
    positions = np.asarray(positions)
    index = np.asarray(index, np.int64)
    n = positions.shape[0]
    node = np.zeros(n, np.int32)
    active = np.arange(n)
    while active.size:
        nd = node[active]
        ax = tree.axis[nd]
        inner = ax != AXIS_LEAF
        active, nd, ax = active[inner], nd[inner], ax[inner]
        if not active.size:
            break
        coord = positions[active, np.minimum(ax, 2)].astype(np.float64)
        by_index = ax == AXIS_INDEX
        if by_index.any():
            coord[by_index] = index[active[by_index]].astype(np.float64)
        node[active] = np.where(coord < tree.value[nd], tree.left[nd], tree.right[nd])
    return tree.tile[node]


def route_boxes_reference(tree: KdTree, lo: np.ndarray, hi: np.ndarray,
                          index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``KdTree.route_boxes`` in vectorised numpy, one tree level at a time (pairs in another order)."""
    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    index = np.asarray(index, np.int64)
    rows = np.arange(lo.shape[0])
    node = np.zeros(lo.shape[0], np.int32)
    out_r, out_t = [], []
    while rows.size:
        ax = tree.axis[node]
        leaf = ax == AXIS_LEAF
        out_r.append(rows[leaf])
        out_t.append(tree.tile[node[leaf]])
        rows, node, ax = rows[~leaf], node[~leaf], ax[~leaf]
        if not rows.size:
            break
        a = np.minimum(ax, 2)
        lo_c, hi_c = lo[rows, a], hi[rows, a]
        by_index = ax == AXIS_INDEX
        if by_index.any():
            lo_c[by_index] = hi_c[by_index] = index[rows[by_index]]
        v = tree.value[node]
        go_l, go_r = lo_c < v, hi_c >= v
        rows = np.concatenate([rows[go_l], rows[go_r]])
        node = np.concatenate([tree.left[node[go_l]], tree.right[node[go_r]]])
    return np.concatenate(out_r), np.concatenate(out_t).astype(np.int32)


@nb.njit(cache=True)
def _route_kernel(axis, value, left, right, tile, pos, idx, out):
    for i in range(pos.shape[0]):
        node = 0
        while axis[node] != AXIS_LEAF:
            a = axis[node]
            c = np.float64(idx[i]) if a == AXIS_INDEX else np.float64(pos[i, a])
            node = left[node] if c < value[node] else right[node]
        out[i] = tile[node]


@nb.njit(cache=True)
def _route_boxes_kernel(axis, value, left, right, tile, lo, hi, idx, stack, counts, out_rows, out_tiles):
    """First call (``out_rows`` empty): ``counts[i]`` = leaves box i touches. Second call: fill ``out_tiles``
    (``out_rows`` holds the row of each pair already, rows in order)."""
    fill = out_rows.shape[0] > 0
    k = 0
    for i in range(lo.shape[0]):
        top = 0
        stack[0] = 0
        c = 0
        while top >= 0:
            node = stack[top]
            top -= 1
            a = axis[node]
            if a == AXIS_LEAF:
                if fill:
                    out_tiles[k] = tile[node]
                    k += 1
                c += 1
                continue
            if a == AXIS_INDEX:
                lo_c = np.float64(idx[i])
                hi_c = lo_c
            else:
                lo_c = lo[i, a]
                hi_c = hi[i, a]
            v = value[node]
            if hi_c >= v:  # pushed first: the left child is visited first
                top += 1
                stack[top] = right[node]
            if lo_c < v:
                top += 1
                stack[top] = left[node]
        counts[i] = c


@nb.njit(cache=True)
def _partition(pos, ext, idx, lo, hi, axis, value):
    """Reorder rows [lo, hi) of pos / ext (when it has rows) / idx so that key < value come first; return
    the first row with key >= value. key = pos[:, axis], or idx when axis == 3."""
    swap_ext = ext.shape[0] > 0
    ne = ext.shape[1]
    i, j = lo, hi - 1
    while i <= j:
        ki = np.float64(idx[i]) if axis == 3 else np.float64(pos[i, axis])
        if ki < value:
            i += 1
            continue
        kj = np.float64(idx[j]) if axis == 3 else np.float64(pos[j, axis])
        if not (kj < value):
            j -= 1
            continue
        for c in range(3):
            t = pos[i, c]
            pos[i, c] = pos[j, c]
            pos[j, c] = t
        if swap_ext:
            for c in range(ne):
                t = ext[i, c]
                ext[i, c] = ext[j, c]
                ext[j, c] = t
        t2 = idx[i]
        idx[i] = idx[j]
        idx[j] = t2
        i += 1
        j -= 1
    return i


def _median_value(col: np.ndarray, m: int) -> float:
    """A split value with 1 <= #(col < v) and #(col >= v) >= 1 (col not constant): the m-th smallest, or the
    smallest value above the minimum when nothing is below the median."""
    part = np.partition(col, m)
    v = part[m]
    if not np.any(part[:m] < v):
        above = part[part > v]
        v = above.min() if above.size else v
    return float(v)


def _choose_split(pos: np.ndarray, idx: np.ndarray, ext: np.ndarray | None) -> tuple[int, float]:
    """(axis, value) for the rows ``pos`` [n, 3] / ``idx`` [n] (/ ``ext`` [n, 3]) of one node (n >= 2)."""
    n = pos.shape[0]
    width = pos.max(axis=0).astype(np.float64) - pos.min(axis=0).astype(np.float64)
    m = n // 2
    if width.max() <= 0:  # every centre coincides: split on the source index, exactly in halves
        return AXIS_INDEX, float(np.partition(idx, m)[m])
    axes = [int(a) for a in np.argsort(-width, kind="stable") if width[a] > 0
            and width[a] >= CANDIDATE_RATIO * width.max()]
    if ext is None or len(axes) == 1:
        return axes[0], _median_value(pos[:, axes[0]], m)
    best = None
    for a in axes:
        v = _median_value(pos[:, a], m)
        cut = int(np.count_nonzero(np.abs(pos[:, a].astype(np.float64) - v) < ext[:, a]))
        if best is None or cut < best[0]:
            best = (cut, a, v)
    return best[1], best[2]


def build_kdtree(positions: np.ndarray, max_per_leaf: int, *, extents: np.ndarray | None = None,
                 index: np.ndarray | None = None, overwrite: bool = False,
                 cell: tuple[np.ndarray, np.ndarray] | None = None) -> KdTree:
    """Split ``positions`` [N, 3] float32 until every leaf holds <= ``max_per_leaf`` centres.

    ``extents`` [N, >= 3]: half widths of each Gaussian's 3-sigma box (``tile.sigma3_half_extents``) in the
    first three columns, to pick split axes that cut few splats (further columns are only permuted along
    with the rows when ``overwrite``); None: always the widest axis.
    ``index`` [N]: the source index of each row (default 0..N-1), used only by index splits.
    ``overwrite``: partition ``positions`` (``extents``, ``index``) in place instead of copies.
    ``cell`` (lo [3], hi [3]): the root's cell, when the tree is a subtree of a larger one (``graft``) or is
    built on a sample of the centres; default the bounding box of ``positions``. Splits depend only on the
    centres, never on the cell.
    """
    if max_per_leaf < 1:
        raise ValueError(f"max_per_leaf must be >= 1, got {max_per_leaf}")
    pos = np.asarray(positions, np.float32)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions has shape {pos.shape}, expected [N, 3]")
    n = pos.shape[0]
    if n == 0:
        raise ValueError("cannot build a kd-tree on zero centres")
    if not (overwrite and pos is positions and pos.flags.c_contiguous):
        pos = np.array(pos, np.float32, order="C", copy=True)
    if index is None:
        idx = np.arange(n, dtype=np.int32 if n < 2**31 else np.int64)
    else:
        idx = np.asarray(index)
        if idx.shape != (n,):
            raise ValueError(f"index has shape {idx.shape}, expected ({n},)")
        if not (overwrite and idx is index and idx.flags.c_contiguous):
            idx = np.array(idx, order="C", copy=True)
    if extents is None:
        ext = np.zeros((0, 3), np.float32)
    else:
        ext = np.asarray(extents, np.float32)
        if ext.ndim != 2 or ext.shape[0] != n or ext.shape[1] < 3:
            raise ValueError(f"extents has shape {ext.shape}, expected ({n}, >= 3)")
        if not (overwrite and ext is extents and ext.flags.c_contiguous):
            ext = np.array(ext, np.float32, order="C", copy=True)

    if cell is None:
        root_lo = pos.min(axis=0).astype(np.float64)
        root_hi = pos.max(axis=0).astype(np.float64)
    else:
        root_lo = np.array(cell[0], np.float64).reshape(3)
        root_hi = np.array(cell[1], np.float64).reshape(3)
    axis, value, left, right, tile, count, clo, chi = [], [], [], [], [], [], [], []
    # stack entries: (lo, hi, cell_lo, cell_hi, parent node, is_right_child)
    stack = [(0, n, root_lo, root_hi, -1, False)]
    n_tiles = 0
    while stack:
        lo, hi, cl, ch, parent, is_right = stack.pop()
        node = len(axis)
        if parent >= 0:
            (right if is_right else left)[parent] = node
        count.append(hi - lo)
        clo.append(cl)
        chi.append(ch)
        left.append(-1)
        right.append(-1)
        if hi - lo <= max_per_leaf:
            axis.append(AXIS_LEAF)
            value.append(0.0)
            tile.append(n_tiles)
            n_tiles += 1
            continue
        a, v = _choose_split(pos[lo:hi], idx[lo:hi], ext[lo:hi] if ext.shape[0] else None)
        mid = _partition(pos, ext, idx, lo, hi, a, v)
        assert lo < mid < hi, "kd split produced an empty child"
        axis.append(a)
        value.append(v)
        tile.append(-1)
        lhi, rlo = ch.copy(), cl.copy()
        if a < 3:
            lhi[a] = v
            rlo[a] = v
        # push right first so the left subtree is numbered (and tiled) first
        stack.append((mid, hi, rlo, ch, node, True))
        stack.append((lo, mid, cl, lhi, node, False))
    return KdTree(
        np.asarray(axis, np.int8), np.asarray(value, np.float64), np.asarray(left, np.int32),
        np.asarray(right, np.int32), np.asarray(tile, np.int32), np.asarray(count, np.int64),
        np.asarray(clo, np.float64).reshape(-1, 3), np.asarray(chi, np.float64).reshape(-1, 3),
    )


def graft(top: KdTree, subtrees: list[KdTree]) -> KdTree:
    """The tree ``top`` with its leaf of tile ``t`` replaced by ``subtrees[t]`` (whose root cell is that leaf's
    cell): nodes renumbered in preorder, tiles renumbered depth first, left first (subtree 0's tiles first),
    the counts of ``top``'s inner nodes summed from the subtrees (``top``'s own counts, e.g. of a sample,
    are dropped). ``route`` / ``route_boxes`` on the result equal routing to a leaf of ``top``, then on in
    that leaf's subtree.
    """
    if len(subtrees) != top.n_tiles:
        raise ValueError(f"{len(subtrees)} subtrees for a tree of {top.n_tiles} leaves")
    cols: list[tuple] = []  # per emitted run of nodes: (axis, value, left, right, tile, count, lo, hi)
    links: list[tuple[int, bool, int]] = []  # (parent, is right child, child) in the result's numbering
    top_inner: list[int] = []
    n_nodes = n_tiles = 0
    stack = [(0, -1, False)]  # (node of top, its parent in the result, is right child)
    while stack:
        node, parent, is_right = stack.pop()
        first = n_nodes
        if top.axis[node] == AXIS_LEAF:
            sub = subtrees[int(top.tile[node])]
            inner = sub.axis != AXIS_LEAF
            cols.append((sub.axis, sub.value, np.where(inner, sub.left + first, -1),
                         np.where(inner, sub.right + first, -1), np.where(inner, -1, sub.tile + n_tiles), sub.count,
                         sub.cell_lo, sub.cell_hi))
            n_nodes += sub.n_nodes
            n_tiles += sub.n_tiles
        else:
            one = slice(node, node + 1)
            cols.append((top.axis[one], top.value[one], [-1], [-1], [-1], [0], top.cell_lo[one], top.cell_hi[one]))
            top_inner.append(first)
            n_nodes += 1
            stack.append((int(top.right[node]), first, True))
            stack.append((int(top.left[node]), first, False))
        if parent >= 0:
            links.append((parent, is_right, first))
    axis, value, left, right, tile, count, lo, hi = (np.concatenate([np.asarray(c[j]) for c in cols])
                                                     for j in range(8))
    left, right = left.astype(np.int32), right.astype(np.int32)
    for parent, is_right, child in links:
        (right if is_right else left)[parent] = child
    count = count.astype(np.int64)
    for i in reversed(top_inner):  # preorder: a node's children come after it
        count[i] = count[left[i]] + count[right[i]]
    return KdTree(axis.astype(np.int8), value.astype(np.float64), left, right, tile.astype(np.int32), count,
                  lo.reshape(-1, 3).astype(np.float64), hi.reshape(-1, 3).astype(np.float64))
