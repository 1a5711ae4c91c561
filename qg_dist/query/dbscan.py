"""DBSCAN on a uniform grid: exact, O(n) memory, numba.

scikit-learn's DBSCAN materialises every point's neighbour list at once (O(n^2) memory on dense data); here
points are bucketed into cells of edge eps, each point scans the 27 cells around it twice (count, then
union-find over core points), so memory is O(n) whatever the density. Time O(sum of neighbourhood sizes).
The fast kernels (``_core_by_cell``, ``_link_by_cell``) look the 27 cells up once per cell, stop a count at
min_samples, join each core pair once and pass over cells already joined; the plain per-point kernels are
kept as their reference (``kernels="points"``).

Semantics match sklearn.cluster.DBSCAN (a point counts itself; core iff >= min_samples points within eps
inclusive); border points go to the cluster of their first core neighbour in scan order, which, as in
sklearn, may differ from another valid assignment when a border point touches two clusters.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from qg_dist.util.narrow import col_bounds
from qg_dist.util.radix import stable_argsort


@nb.njit(cache=True, nogil=True)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@nb.njit(cache=True)
def _cell_range(ukeys, starts, key):
    j = np.searchsorted(ukeys, key)
    if j < ukeys.shape[0] and ukeys[j] == key:
        return starts[j], starts[j + 1]
    return 0, 0


@nb.njit(parallel=True, cache=True)
def _count_neighbours(pts, cells, ukeys, starts, ny, nz, eps2):
    n = pts.shape[0]
    counts = np.zeros(n, np.int64)
    for i in nb.prange(n):
        ci = cells[i]
        cx, r = ci // (ny * nz), ci % (ny * nz)
        cy, cz = r // nz, r % nz
        c = 0
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                for dz in range(-1, 2):
                    a, b = _cell_range(ukeys, starts, (cx + dx) * ny * nz + (cy + dy) * nz + (cz + dz))
                    for j in range(a, b):
                        d0 = pts[i, 0] - pts[j, 0]
                        d1 = pts[i, 1] - pts[j, 1]
                        d2 = pts[i, 2] - pts[j, 2]
                        if d0 * d0 + d1 * d1 + d2 * d2 <= eps2:
                            c += 1
        counts[i] = c
    return counts


@nb.njit(cache=True)
def _link(pts, cells, ukeys, starts, ny, nz, eps2, core):
    n = pts.shape[0]
    parent = np.arange(n)
    border_of = np.full(n, -1, np.int64)
    for i in range(n):
        ci = cells[i]
        cx, r = ci // (ny * nz), ci % (ny * nz)
        cy, cz = r // nz, r % nz
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                for dz in range(-1, 2):
                    a, b = _cell_range(ukeys, starts, (cx + dx) * ny * nz + (cy + dy) * nz + (cz + dz))
                    for j in range(a, b):
                        if not core[j]:
                            continue
                        d0 = pts[i, 0] - pts[j, 0]
                        d1 = pts[i, 1] - pts[j, 1]
                        d2 = pts[i, 2] - pts[j, 2]
                        if d0 * d0 + d1 * d1 + d2 * d2 <= eps2:
                            if core[i]:
                                ri, rj = _find(parent, i), _find(parent, j)
                                if ri != rj:
                                    parent[max(ri, rj)] = min(ri, rj)
                            elif border_of[i] < 0:
                                border_of[i] = j
    return _labels(parent, border_of, core)


@nb.njit(inline="always")
def _neighbour_slots(ukeys, starts, key, ny, nz, lo, hi, cell_of):
    """The point ranges [lo[k], hi[k]) of the 27 cells around cell ``key``, in the scan order dx, dy, dz, and
    the index into ukeys of each one's cell (-1 where it is empty). The three dz cells of a (dx, dy) are
    consecutive keys: one binary search finds all three."""
    cx, r = key // (ny * nz), key % (ny * nz)
    cy, cz = r // nz, r % nz
    m = ukeys.shape[0]
    k = 0
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            base = (cx + dx) * ny * nz + (cy + dy) * nz + (cz - 1)
            j = np.searchsorted(ukeys, base)
            for dz in range(3):
                if j < m and ukeys[j] == base + dz:
                    lo[k], hi[k], cell_of[k] = starts[j], starts[j + 1], j
                    j += 1
                else:
                    lo[k], hi[k], cell_of[k] = 0, 0, -1
                k += 1


@nb.njit(inline="always")
def _within(pts, p0, p1, p2, j, eps2):
    d0 = p0 - pts[j, 0]
    d1 = p1 - pts[j, 1]
    d2 = p2 - pts[j, 2]
    return d0 * d0 + d1 * d1 + d2 * d2 <= eps2


@nb.njit(parallel=True, cache=True, nogil=True)
def _core_by_cell(pts, ukeys, starts, ny, nz, eps2, min_samples):
    """bool [n]: = _count_neighbours(...) >= min_samples, a cell at a time: the 27 neighbour cells are looked
    up once per cell, not once per point (points are sorted by cell), and a point's count stops at
    the first cell that takes it to min_samples (only whether it reaches it matters), its own cell first."""
    n = pts.shape[0]
    core = np.zeros(n, np.bool_)
    for c in nb.prange(ukeys.shape[0]):
        lo = np.empty(27, np.int64)
        hi = np.empty(27, np.int64)
        _neighbour_slots(ukeys, starts, ukeys[c], ny, nz, lo, hi, np.empty(27, np.int64))
        lo[13], lo[0] = lo[0], lo[13]  # slot 13 is (0, 0, 0): the point's own cell, scanned first
        hi[13], hi[0] = hi[0], hi[13]
        for i in range(starts[c], starts[c + 1]):
            p0, p1, p2 = pts[i, 0], pts[i, 1], pts[i, 2]
            m = 0
            for k in range(27):
                for j in range(lo[k], hi[k]):  # a whole cell at a time: the loop vectorises
                    if _within(pts, p0, p1, p2, j, eps2):
                        m += 1
                if m >= min_samples:
                    break
            core[i] = m >= min_samples
    return core


@nb.njit(cache=True, nogil=True)
def _link_by_cell(pts, ukeys, starts, ny, nz, eps2, core):
    """= _link (the same labels), a cell at a time. Neighbour cells are looked up once per cell. A core pair
    is joined once, from its higher index (union is symmetric), so a core point looks only at cells already
    done. A done cell whose core points are all one component (``whole``: they stay one, unions only merge)
    is passed over when its component is the point's own, and otherwise joined at its first core point
    within eps (its others have the same root). A border point stops at its first core neighbour in the
    scan order over all 27 cells (the one _link keeps). A cell with no core point is passed over."""
    n = pts.shape[0]
    m = ukeys.shape[0]
    ncore = np.zeros(n + 1, np.int64)  # ncore[b] - ncore[a]: core points in [a, b)
    for i in range(n):
        ncore[i + 1] = ncore[i] + (1 if core[i] else 0)
    parent = np.arange(n)
    border_of = np.full(n, -1, np.int64)
    whole = np.zeros(m, np.bool_)  # cell done and its core points one component
    rep = np.full(m, -1, np.int64)  # a core point of the cell
    lo = np.empty(27, np.int64)
    hi = np.empty(27, np.int64)
    cell_of = np.empty(27, np.int64)  # the cell index of each neighbour slot (-1: empty)
    for c in range(m):
        _neighbour_slots(ukeys, starts, ukeys[c], ny, nz, lo, hi, cell_of)
        for i in range(starts[c], starts[c + 1]):
            p0, p1, p2 = pts[i, 0], pts[i, 1], pts[i, 2]
            if core[i]:
                ri = _find(parent, i)  # i's root, kept current as i joins others
                for k in range(27):
                    a, b = lo[k], min(hi[k], i)
                    if b <= a or ncore[b] == ncore[a]:
                        continue
                    ck = cell_of[k]
                    one = ck >= 0 and ck < c and whole[ck]
                    if one and _find(parent, rep[ck]) == ri:
                        continue
                    for j in range(a, b):
                        if core[j] and _within(pts, p0, p1, p2, j, eps2):
                            rj = _find(parent, j)
                            if rj != ri:
                                if ri < rj:
                                    parent[rj] = ri
                                else:
                                    parent[ri] = rj
                                    ri = rj
                            if one:
                                break
            else:
                found = False
                for k in range(27):
                    if ncore[hi[k]] == ncore[lo[k]]:
                        continue
                    for j in range(lo[k], hi[k]):
                        if core[j] and _within(pts, p0, p1, p2, j, eps2):
                            border_of[i] = j
                            found = True
                            break
                    if found:
                        break
        r = -1
        ok = True
        for i in range(starts[c], starts[c + 1]):
            if core[i]:
                ri = _find(parent, i)
                if r < 0:
                    r = ri
                    rep[c] = i
                elif ri != r:
                    ok = False
                    break
        whole[c] = ok and r >= 0
    return _labels(parent, border_of, core)


@nb.njit(cache=True, nogil=True)
def _labels(parent, border_of, core):
    n = parent.shape[0]
    labels = np.full(n, -1, np.int64)
    root_label = np.full(n, -1, np.int64)
    k = 0
    for i in range(n):
        if core[i]:
            r = _find(parent, i)
            if root_label[r] < 0:
                root_label[r] = k
                k += 1
            labels[i] = root_label[r]
    for i in range(n):
        if not core[i] and border_of[i] >= 0:
            labels[i] = labels[border_of[i]]
    return labels


def dbscan(points: np.ndarray, eps: float, min_samples: int, *, kernels: str = "cells") -> np.ndarray:
    """Labels [n] int64 (clusters 0..k-1 in order of their first core point, -1 noise) of points [n, 3].

    ``kernels``: "cells" (neighbour cells looked up once per cell; the default) or "points" (once per point:
    the plain kernels, the reference the fast ones are tested against); both give the same labels."""
    pts = np.asarray(points, np.float64)
    n = len(pts)
    if n == 0:
        return np.empty(0, np.int64)
    if not eps > 0 or min_samples < 1:
        raise ValueError(f"need eps > 0 and min_samples >= 1, got {eps}, {min_samples}")
    if kernels not in ("cells", "points"):
        raise ValueError(f"unknown kernels {kernels!r} (cells, points)")
    if kernels == "cells":
        pts_s, cells_s, order, ukeys, starts, ny, nz = _grid(pts, float(eps))
    else:
        pts_s, cells_s, order, ukeys, starts, ny, nz = _grid_reference(pts, float(eps))
    if kernels == "cells":
        core = _core_by_cell(pts_s, ukeys, starts, ny, nz, eps * eps, int(min_samples))
        if not core.any():  # no core point: all noise
            return np.full(n, -1, np.int64)
        labels_s = _link_by_cell(pts_s, ukeys, starts, ny, nz, eps * eps, core)
    else:
        counts = _count_neighbours(pts_s, cells_s, ukeys, starts, ny, nz, eps * eps)
        labels_s = _link(pts_s, cells_s, ukeys, starts, ny, nz, eps * eps, counts >= min_samples)
    return _in_input_order(labels_s, order)


def _grid_reference(pts: np.ndarray, eps: float):
    """(points sorted by cell, their cell keys, the sort order, the occupied cells' keys, their starts
    [cells + 1], ny, nz) of a grid of edge eps, in numpy: the reference of ``_grid``."""
    n = len(pts)
    idx = np.floor((pts - pts.min(axis=0)) / eps).astype(np.int64) + 1  # +1: neighbours of cell 0 stay >= 0
    nx, ny, nz = (idx.max(axis=0) + 2).tolist()
    if float(nx) * ny * nz > 2**62:
        raise ValueError("eps is too small for the extent of the points (grid would overflow int64)")
    cells = (idx[:, 0] * ny + idx[:, 1]) * nz + idx[:, 2]
    order = np.argsort(cells, kind="stable")
    pts_s, cells_s = np.ascontiguousarray(pts[order]), cells[order]
    first = np.ones(n, bool)  # cells_s is sorted: a cell starts where its key changes (= np.unique)
    first[1:] = cells_s[1:] != cells_s[:-1]
    starts = np.append(np.flatnonzero(first), n).astype(np.int64)
    return pts_s, cells_s, order, cells_s[first], starts, ny, nz


def _grid(pts: np.ndarray, eps: float):
    """= ``_grid_reference``: the keys in a numba pass, a radix sort, the gather and the cell starts in another."""
    lo, top = col_bounds(pts)
    idx_max = np.floor((top - lo) / eps).astype(np.int64) + 1
    nx, ny, nz = (idx_max + 2).tolist()
    if float(nx) * ny * nz > 2**62:
        raise ValueError("eps is too small for the extent of the points (grid would overflow int64)")
    cells = _cell_keys(pts, lo, eps, ny, nz)
    order = stable_argsort(cells)
    pts_s, cells_s, ukeys, starts = _sorted_cells(pts, cells, order)
    return pts_s, cells_s, order, ukeys, starts, ny, nz


@nb.njit(cache=True, nogil=True)
def _cell_keys(pts, lo, eps, ny, nz):
    n = pts.shape[0]
    cells = np.empty(n, np.int64)
    for i in range(n):  # the same float operations as the reference: floor((p - lo) / eps) + 1
        x = np.int64(np.floor((pts[i, 0] - lo[0]) / eps)) + 1
        y = np.int64(np.floor((pts[i, 1] - lo[1]) / eps)) + 1
        z = np.int64(np.floor((pts[i, 2] - lo[2]) / eps)) + 1
        cells[i] = (x * ny + y) * nz + z
    return cells


@nb.njit(cache=True, nogil=True)
def _sorted_cells(pts, cells, order):
    n = pts.shape[0]
    pts_s = np.empty((n, 3))
    cells_s = np.empty(n, np.int64)
    m = 0
    for k in range(n):
        i = order[k]
        pts_s[k, 0], pts_s[k, 1], pts_s[k, 2] = pts[i, 0], pts[i, 1], pts[i, 2]
        cells_s[k] = cells[i]
        if k == 0 or cells_s[k] != cells_s[k - 1]:
            m += 1
    ukeys = np.empty(m, np.int64)
    starts = np.empty(m + 1, np.int64)
    j = 0
    for k in range(n):
        if k == 0 or cells_s[k] != cells_s[k - 1]:
            ukeys[j] = cells_s[k]
            starts[j] = k
            j += 1
    starts[m] = n
    return pts_s, cells_s, ukeys, starts


@nb.njit(cache=True, nogil=True)
def _in_input_order(labels_s, order):
    """The labels of the sorted points back in input order, renumbered by first appearance there, so that
    labels do not depend on the grid."""
    n = labels_s.shape[0]
    labels = np.empty(n, np.int64)
    for i in range(n):
        labels[order[i]] = labels_s[i]
    remap = np.full(n + 1, -1, np.int64)
    k = 0
    for i in range(n):
        c = labels[i]
        if c >= 0:
            if remap[c] < 0:
                remap[c] = k
                k += 1
            labels[i] = remap[c]
    return labels
