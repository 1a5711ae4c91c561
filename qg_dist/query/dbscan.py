"""DBSCAN on a uniform grid: exact, O(n) memory, numba.

scikit-learn's DBSCAN materialises every point's neighbour list at once (O(n^2) memory on dense data); here
points are bucketed into cells of edge eps, each point scans the 27 cells around it twice (count, then
union-find over core points), so memory is O(n) whatever the density. Time O(sum of neighbourhood sizes).

Semantics match sklearn.cluster.DBSCAN (a point counts itself; core iff >= min_samples points within eps
inclusive); border points go to the cluster of their first core neighbour in scan order, which, as in
sklearn, may differ from another valid assignment when a border point touches two clusters.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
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


def dbscan(points: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """Labels [n] int64 (clusters 0..k-1 in order of their first core point, -1 noise) of points [n, 3]."""
    pts = np.asarray(points, np.float64)
    n = len(pts)
    if n == 0:
        return np.empty(0, np.int64)
    if not eps > 0 or min_samples < 1:
        raise ValueError(f"need eps > 0 and min_samples >= 1, got {eps}, {min_samples}")
    idx = np.floor((pts - pts.min(axis=0)) / eps).astype(np.int64) + 1  # +1: neighbours of cell 0 stay >= 0
    nx, ny, nz = (idx.max(axis=0) + 2).tolist()
    if float(nx) * ny * nz > 2**62:
        raise ValueError("eps is too small for the extent of the points (grid would overflow int64)")
    cells = (idx[:, 0] * ny + idx[:, 1]) * nz + idx[:, 2]
    order = np.argsort(cells, kind="stable")
    pts_s, cells_s = np.ascontiguousarray(pts[order]), cells[order]
    ukeys, starts = np.unique(cells_s, return_index=True)
    starts = np.append(starts, n).astype(np.int64)
    counts = _count_neighbours(pts_s, cells_s, ukeys, starts, ny, nz, eps * eps)
    labels_s = _link(pts_s, cells_s, ukeys, starts, ny, nz, eps * eps, counts >= min_samples)
    labels = np.empty(n, np.int64)
    labels[order] = labels_s
    # renumber by first appearance in input order, so labels don't depend on the grid
    uniq, first = np.unique(labels[labels >= 0], return_index=True)
    remap = np.full(labels.max() + 2 if len(uniq) else 1, -1, np.int64)
    remap[uniq[np.argsort(first)]] = np.arange(len(uniq))
    return np.where(labels >= 0, remap[np.maximum(labels, 0)], -1)
