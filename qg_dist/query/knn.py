"""Exact k-th nearest-neighbour distances on a uniform grid (numba): the clustering's scale estimate.

    d = kth_neighbour_distance(points, queries, k)   # [m] float64, distance from each query to its k-th
                                                     # nearest point (a query that is itself a point counts
                                                     # itself as its 0-th neighbour, as cKDTree does)
    d = nearest_within(points, queries, radius)      # the nearest distance where it is <= radius, else inf

The points are bucketed on a grid of about ``per_cell`` points per cell of their box; each query visits shells
of cells around its own, nearest first, and stops once it holds k + 1 candidates no farther than the radius
the visited shells cover, so the answer is exact for any cell edge (tested against scipy's cKDTree). Points
on surfaces (lifted candidates: facades, canopies) fill a few cells of their box, each with many points: a
pilot of ~256 queries on that grid measures the k-th distance, and the grid is made again with that edge (as
far as the cell bound allows), so a query scans ~50 points instead of ~300 (a building's 20,000 queries:
14-15 ms instead of 18-19 ms; what is left is the walk over the shells' cells). Queries go in the order
of their cells (the points they read stay in cache), and a row of cells along x is one run of the sorted
points. It replaces a cKDTree whose import alone (scipy.spatial, ~0.6 s) was a tenth of a warm query. Memory: O(n) for the sorted points and
their cell keys, O(cells) offsets with cells <= 8 n; time ~ O(m k) for points spread over surfaces.

With a ``radius`` (``nearest_within``), a query farther than it from the points' bounding box is answered at
once and the others stop once the shells cover it. Without one, a query far from every point walks shells
out to the whole grid: phase 1's join (qg_dist/query/cluster.py) asks whether any point of each other
cluster, some across the city, lies within eps of C1, and walking that way took 1.3 s of a warm 10^7 query.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from qg_dist.util.narrow import col_bounds
from qg_dist.util.radix import stable_argsort


def kth_neighbour_distance(points: np.ndarray, queries: np.ndarray, k: int, *, per_cell: float = 4.0,
                           radius: float = math.inf) -> np.ndarray:
    """[m] float64: Euclidean distance from each of queries [m, 3] to its k-th nearest of points [n, 3]
    (k >= 0; k = 0 is the nearest). inf where fewer than k + 1 points exist, and (``radius``) where that
    distance exceeds ``radius``: the distances within it are the same as without it."""
    pts = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
    q = np.ascontiguousarray(queries, np.float64).reshape(-1, 3)
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    n = len(pts)
    if len(q) == 0:
        return np.zeros(0)
    if n < k + 1:
        return np.full(len(q), np.inf)
    lo, top = col_bounds(pts)
    ext = np.maximum(top - lo, 1e-9)

    def grid(h: float) -> tuple[float, np.ndarray]:  # the edge clamped so the grid has <= 8 n cells
        h = max(h, float(ext.max()) / 2048.0, 1e-12)
        while np.prod(np.floor(ext / h) + 1) > 8 * n + 64:
            h *= 1.5
        return h, (np.floor(ext / h) + 1).astype(np.int64)

    h, dims = grid(float(np.cbrt(np.prod(ext) * per_cell / n)))  # ~per_cell points per cell on a volume fill
    sorted_pts, start = _bucket(pts, lo, float(h), dims)
    if radius == math.inf and n >= PILOT_MIN and len(q) >= PILOT_MIN:  # the edge the k-th distance asks for
        probe = q[:: max(1, len(q) // PILOT)]
        d = _kth(sorted_pts, start, dims, lo, top, h, probe, int(k), np.arange(len(probe)), math.inf)
        d = d[np.isfinite(d)]
        if len(d):
            h2, dims2 = grid(float(np.median(d)))
            if h2 < h:
                h, dims = h2, dims2
                sorted_pts, start = _bucket(pts, lo, float(h), dims)
    cell = np.minimum(np.maximum(np.floor((q - lo) / h), 0), dims - 1).astype(np.int64)
    order = stable_argsort(cell[:, 0] + dims[0] * (cell[:, 1] + dims[1] * cell[:, 2]))
    return _kth(sorted_pts, start, dims, lo, top, h, q, int(k), order, float(radius))


PILOT = 256  # queries of the pilot that sets the cell edge
PILOT_MIN = 2048  # fewer points or queries: the volume-fill grid as it is


def nearest_within(points: np.ndarray, queries: np.ndarray, radius: float) -> np.ndarray:
    """[m] float64: the distance from each query to its nearest point where it is <= ``radius``, else inf
    (= ``np.where(d <= radius, d, inf)`` of ``kth_neighbour_distance(points, queries, 0)``, the same values)."""
    if not radius >= 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    return kth_neighbour_distance(points, queries, 0, radius=radius)


def bucket_reference(pts: np.ndarray, lo: np.ndarray, h: float, dims: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(points sorted by cell, stably; start [cells + 1]: the points before each cell) in numpy: the
    reference of ``_bucket``."""
    cell = np.minimum(np.floor((pts - lo) / h).astype(np.int64), dims - 1)
    key = cell[:, 0] + dims[0] * (cell[:, 1] + dims[1] * cell[:, 2])
    order = np.argsort(key, kind="stable")
    start = np.zeros(int(np.prod(dims)) + 1, np.int64)
    np.cumsum(np.bincount(key, minlength=int(np.prod(dims))), out=start[1:])
    return np.ascontiguousarray(pts[order]), start


@njit(cache=True, nogil=True)
def _bucket(pts, lo, h, dims):
    """= bucket_reference: a counting sort by cell key (keys < cells <= 8 n + 64), two passes over the points."""
    n = pts.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    key = np.empty(n, np.int64)
    start = np.zeros(nx * ny * nz + 1, np.int64)
    for i in range(n):
        cx = min(int(math.floor((pts[i, 0] - lo[0]) / h)), nx - 1)
        cy = min(int(math.floor((pts[i, 1] - lo[1]) / h)), ny - 1)
        cz = min(int(math.floor((pts[i, 2] - lo[2]) / h)), nz - 1)
        key[i] = cx + nx * (cy + ny * cz)
        start[key[i] + 1] += 1
    for c in range(nx * ny * nz):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    out = np.empty_like(pts)
    for i in range(n):
        j = fill[key[i]]
        fill[key[i]] += 1
        out[j, 0], out[j, 1], out[j, 2] = pts[i, 0], pts[i, 1], pts[i, 2]
    return out, start


@njit(inline="always")
def _scan(pts, j0, j1, qx, qy, qz, best, k):
    """Insert the points [j0, j1) into ``best`` (the k + 1 smallest squared distances, ascending)."""
    for j in range(j0, j1):
        dx = pts[j, 0] - qx
        dy = pts[j, 1] - qy
        dz = pts[j, 2] - qz
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < best[k]:
            p = k
            while p > 0 and best[p - 1] > d2:
                best[p] = best[p - 1]
                p -= 1
            best[p] = d2


@njit(parallel=True, cache=True, nogil=True)
def _kth(pts, start, dims, lo, top, h, q, k, order, radius):
    """out[i]: the k-th distance of query i; the queries taken in ``order`` (by cell), in chunks on the threads."""
    m = q.shape[0]
    out = np.empty(m)
    nx, ny, nz = dims[0], dims[1], dims[2]
    rmax = max(nx, max(ny, nz))
    # a margin against rounding: nothing within ``radius`` is ever skipped (the kept distances are exact)
    reach = radius * (1.0 + 1e-9) + 1e-300
    chunks = min(m, 256)
    for b in prange(chunks):
        best = np.empty(k + 1)  # squared distances, ascending
        for t in range(b * m // chunks, (b + 1) * m // chunks):
            i = order[t]
            best[:] = np.inf
            qx, qy, qz = q[i, 0], q[i, 1], q[i, 2]
            if reach < np.inf:  # every point lies in the box [lo, top]: farther than reach from it, none is near
                gap = 0.0
                for d, x in ((0, qx), (1, qy), (2, qz)):
                    g = max(lo[d] - x, x - top[d], 0.0)
                    gap += g * g
                if gap > reach * reach:
                    out[i] = np.inf
                    continue
            cx = min(max(int(math.floor((qx - lo[0]) / h)), 0), nx - 1)
            cy = min(max(int(math.floor((qy - lo[1]) / h)), 0), ny - 1)
            cz = min(max(int(math.floor((qz - lo[2]) / h)), 0), nz - 1)
            # distance from the query to the faces of its cell box, the part of a shell's radius it cannot rely on
            slack = 0.0
            for d, c, x in ((0, cx, qx), (1, cy, qy), (2, cz, qz)):
                a = lo[d] + c * h
                slack = max(slack, max(a - x, x - (a + h)))  # > 0 only when the query is outside the grid
            for r in range(rmax + 1):
                for z in range(max(cz - r, 0), min(cz + r, nz - 1) + 1):
                    for y in range(max(cy - r, 0), min(cy + r, ny - 1) + 1):
                        if abs(z - cz) == r or abs(y - cy) == r:  # a face row of the shell: its cells are one run
                            x0, x1 = max(cx - r, 0), min(cx + r, nx - 1)
                            c = x0 + nx * (y + ny * z)
                            _scan(pts, start[c], start[c + x1 - x0 + 1], qx, qy, qz, best, k)
                        else:  # an inner row: only its two cells on the shell
                            if cx - r >= 0:
                                c = cx - r + nx * (y + ny * z)
                                _scan(pts, start[c], start[c + 1], qx, qy, qz, best, k)
                            if r > 0 and cx + r < nx:
                                c = cx + r + nx * (y + ny * z)
                                _scan(pts, start[c], start[c + 1], qx, qy, qz, best, k)
                # every point outside the shells visited is farther than r * h - slack
                cover = r * h - slack
                if best[k] < np.inf and cover > 0.0 and best[k] <= cover * cover:
                    break
                if cover > reach:  # what is left lies beyond the radius
                    break
            d = math.sqrt(best[k])
            out[i] = d if d <= radius else np.inf
    return out
