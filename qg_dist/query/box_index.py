"""A uniform grid over the scene's centres, so that a box query costs what the box holds, not the scene.

    index = BoxIndex(positions)          # [N, 3] float32/float64; one counting sort, O(N)
    ids = index.in_box(lo, hi)           # sorted ids with lo <= p <= hi on every axis, = the full scan

Completion asks, per instance, for the centres in a box around its core (two boxes with a ground column):
over an [N, 3] array in memory that was a scan of all N centres per box, ~4 ms at 10^6 and ~40 ms at 10^7,
eleven times for a category query of eleven buildings. Here the centres are bucketed once on a grid of about
``PER_CELL`` centres per cell (the cell count capped at N / ``PER_CELL`` + 64); a box visits only the cells
it meets, tests each centre there exactly as the scan does, and sorts what it keeps. Results equal the scan
bit for bit (tests/test_box_index.py), non-finite centres included: they are in no cell and no finite box
holds them, and a box that is not finite goes to the scan.

Cost: build O(N) time, 4 or 8 bytes per centre (the ids in cell order) plus 8 per cell; a query
O(cells met + centres in them + k log k) for k kept. A box meeting more than ``SCAN_SHARE`` of the cells goes
to the scan, which is then as cheap.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

PER_CELL = 16.0  # centres per cell on a volume fill
SCAN_SHARE = 0.25  # boxes meeting more of the cells than this are answered by the scan


class BoxIndex:
    def __init__(self, positions: np.ndarray):
        pts = positions
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.dtype not in (np.float32, np.float64) or not pts.flags.c_contiguous:
            raise ValueError("BoxIndex needs a C-contiguous [N, 3] float32 or float64 array")
        self.pts = pts
        n = len(pts)
        nf, lo, hi = _finite_bounds(pts)
        # centres spread past float64's range (|x| ~ 1e308 both ways) give no grid: every box goes to the scan
        with np.errstate(over="ignore"):
            self.scan_only = bool(nf > 0 and not np.isfinite(hi - lo).all())
        if nf == 0 or self.scan_only:
            self.lo = np.zeros(3)
            self.h = 1.0
            self.dims = np.ones(3, np.int64)
        else:
            self.lo = lo
            ext = np.maximum(hi - lo, 1e-9)
            cells_max = nf / PER_CELL + 64
            h = float(np.cbrt(np.prod(ext) * PER_CELL / nf))
            h = max(h, float(ext.max()) / 4096.0, 1e-12)
            while np.prod(np.floor(ext / h) + 1) > cells_max:
                h *= 1.25
            self.h = h
            self.dims = (np.floor(ext / h) + 1).astype(np.int64)
        id_type = np.int32 if n < 2**31 else np.int64
        self.order, self.start = _bucket(pts, self.lo, float(self.h), self.dims, np.empty(0, id_type))
        self.n_cells = int(np.prod(self.dims))

    @property
    def nbytes(self) -> int:
        return int(self.order.nbytes + self.start.nbytes)

    def in_box(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
        """Sorted int64 ids of the centres in [lo, hi] (float64 [3] each), or None when the scan is as cheap
        (the box meets most cells) or needed (a box that is not finite)."""
        if self.scan_only or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            return None
        if np.any(lo > hi) or len(self.order) == 0:  # (scan_only has returned: order is every finite centre)
            return np.zeros(0, np.int64)
        c0 = np.floor((lo - self.lo) / self.h)
        c1 = np.floor((hi - self.lo) / self.h)
        if np.any(c1 < 0) or np.any(c0 > self.dims - 1):
            return np.zeros(0, np.int64)  # the box misses every finite centre
        c0 = np.maximum(c0, 0).astype(np.int64)
        c1 = np.minimum(c1, self.dims - 1).astype(np.int64)
        if np.prod(c1 - c0 + 1) > SCAN_SHARE * self.n_cells:
            return None
        ids = _collect(self.pts, self.order, self.start, self.dims, c0, c1, lo, hi)
        ids.sort()
        return ids


@nb.njit(cache=True, nogil=True)
def _finite_bounds(pts):
    """(count, lo [3], hi [3]) of the finite centres, float64 (numpy's axis-0 min of [N, 3] is ~10x slower)."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    nf = 0
    for i in range(pts.shape[0]):
        x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
            nf += 1
            lo[0] = min(lo[0], x)
            lo[1] = min(lo[1], y)
            lo[2] = min(lo[2], z)
            hi[0] = max(hi[0], x)
            hi[1] = max(hi[1], y)
            hi[2] = max(hi[2], z)
    return nf, lo, hi


@nb.njit(cache=True, nogil=True)
def _cell(x, lo, h, dim):
    return min(max(int(math.floor((x - lo) / h)), 0), dim - 1)


@nb.njit(parallel=True, cache=True, nogil=True)
def _keys(pts, lo, h, dims):
    """Cell key of every centre (-1: not finite), both cores."""
    n = pts.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    key = np.empty(n, np.int64)
    for i in nb.prange(n):
        x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
            key[i] = _cell(x, lo[0], h, nx) + nx * (_cell(y, lo[1], h, ny) + ny * _cell(z, lo[2], h, nz))
        else:
            key[i] = -1
    return key


@nb.njit(cache=True, nogil=True)
def _bucket(pts, lo, h, dims, like):
    """(ids in cell order, start [cells + 1]) by a counting sort; non-finite centres are left out."""
    key = _keys(pts, lo, h, dims)
    n = pts.shape[0]
    cells = dims[0] * dims[1] * dims[2]
    start = np.zeros(cells + 1, np.int64)
    for i in range(n):
        if key[i] >= 0:
            start[key[i] + 1] += 1
    for c in range(cells):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(start[cells], like.dtype)
    for i in range(n):
        k = key[i]
        if k >= 0:
            order[fill[k]] = i
            fill[k] += 1
    return order, start


@nb.njit(cache=True, nogil=True)
def _collect(pts, order, start, dims, c0, c1, lo, hi):
    """The ids of the centres in [lo, hi] among the cells c0..c1 (inclusive), in cell order."""
    nx, ny = dims[0], dims[1]
    total = 0
    for z in range(c0[2], c1[2] + 1):
        for y in range(c0[1], c1[1] + 1):
            row = nx * (y + ny * z)
            total += start[row + c1[0] + 1] - start[row + c0[0]]  # a row's cells are contiguous
    out = np.empty(total, np.int64)
    k = 0
    for z in range(c0[2], c1[2] + 1):
        for y in range(c0[1], c1[1] + 1):
            row = nx * (y + ny * z)
            for j in range(start[row + c0[0]], start[row + c1[0] + 1]):
                i = order[j]
                x, yy, zz = pts[i, 0], pts[i, 1], pts[i, 2]
                if lo[0] <= x <= hi[0] and lo[1] <= yy <= hi[1] and lo[2] <= zz <= hi[2]:
                    out[k] = i
                    k += 1
    return out[:k]


__all__ = ["BoxIndex", "PER_CELL", "SCAN_SHARE"]
