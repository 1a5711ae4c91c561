"""Mean distance from query points to a growing point set, with a bounded-error voxel estimator.

Temporal fusion needs d(p) = mean_{q in F} ||p - q|| for every candidate p; exactly that is O(|P| |F|).
``VoxelSummary`` keeps F as counts on a voxel grid of edge ``s`` and estimates

    d_est(p) = sum_j n_j ||p - v_j|| / |F|          (v_j: centre of voxel j, n_j: points of F in it)

By the triangle inequality each term differs from the exact ||p - q|| by at most ||q - v(q)||, so

    |d_est(p) - d(p)| <= B = sum_q ||q - v(q)|| / |F| <= s * sqrt(3) / 2        for every p.

B is tracked exactly as points arrive and is returned with every estimate. The grid starts at
``extent / resolution`` and doubles its edge whenever more than ``max_voxels`` voxels are occupied (the bound
then grows by the distance each voxel's centre moved, still exact). Cost per estimate: O(|P| * voxels),
memory O(voxels), independent of |F|.

The estimate's sum runs in float32 (the square root is what the kernel waits on, and float32 gives twice the
lanes per instruction: 3.9x faster on this machine's AVX-512) on coordinates taken relative to the summary's
first voxel. Its rounding is bounded and added to ``bound``: with unit roundoff u = 2^-24, k voxels and
coordinates within R of the origin, each distance is off by at most sqrt(3) u R twice (rounding the two
points) plus 5 u of itself (differences, squares, sum, root), each weight and product by u, and a sum of k
terms by (k - 1) u of the total, so |d_f32 - d_est| <= (k + 8) u d_est + 2 sqrt(3) u R: about 10^-4 of the
distance at 4096 voxels, against B's ~10^-2. ``exact_mean_distance``, the reference, stays in float64.

``bounds(p)`` brackets what ``estimate(p)`` returns, lo <= estimate <= hi for every row, at a fraction of its
cost, so that fusion can decide most candidates without the estimate (qg_dist/query/fusion.py). The voxels
are grouped ``GROUP``^3 to a group, each group replaced by its weighted centroid V: by convexity of
||p - .||, sum_j n_j ||p - v_j|| >= N ||p - V|| (the lower bound), and with a = sum_j n_j ||v_j - V||,
b = sum_j n_j ||v_j - V||^2 / 2 and r = max_j ||v_j - V||, the first-order terms cancel at the centroid, so
sum_j n_j ||p - v_j|| <= N ||p - V|| + min(a, b / (||p - V|| - r)) (the Hessian of ||p - .|| is at most
1 / distance; the second term only when ||p - V|| > r). Far groups, most of them, bound to ~r^2 / distance.
Both sides are widened by the float32 rounding of this sum and of the estimate's (the bound above), doubled.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from qg_dist.util.narrow import col_bounds, col_ptp, row_norm, rows_all


@nb.njit(parallel=True, cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _weighted_mean_dist_soa(p, cx, cy, cz, weights, zero):
    # in the precision of the inputs and ``zero`` (float64 for the reference, float32 for estimates: the module
    # docstring bounds it); reassociating the sum lets it vectorise over the centres (3x faster; the order of a sum of k
    # positive terms changes its value by ~k ulp, nothing beside the estimator's bound)
    m, k = p.shape[0], cx.shape[0]
    out = np.empty(m)
    for i in nb.prange(m):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        s = zero
        for j in range(k):
            dx = px - cx[j]
            dy = py - cy[j]
            dz = pz - cz[j]
            s += weights[j] * np.sqrt(dx * dx + dy * dy + dz * dz)
        out[i] = s
    return out


U32 = 2.0 ** -24  # float32 unit roundoff
GROUP = 4  # voxels per axis in a group of ``bounds``


@nb.njit(parallel=True, cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _bracket_soa(p, gx, gy, gz, w, a, b, r):
    # [m] (s, e): s = sum_G w_G ||p - V_G||, e = sum_G min(a_G, b_G / (||p - V_G|| - r_G)) (module docstring);
    # float32 like the estimate; ``max(den, tiny)`` keeps it branch-free (a near group takes a_G)
    m, k = p.shape[0], gx.shape[0]
    s_out = np.empty(m)
    e_out = np.empty(m)
    tiny = np.float32(1e-30)
    for i in nb.prange(m):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        s = np.float32(0.0)
        e = np.float32(0.0)
        for j in range(k):
            dx = px - gx[j]
            dy = py - gy[j]
            dz = pz - gz[j]
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            s += w[j] * d
            e += min(a[j], b[j] / max(d - r[j], tiny))
        s_out[i] = s
        e_out[i] = e
    return s_out, e_out


def _weighted_mean_dist(p, centres, weights):  # p [m,3], centres [k,3], weights [k] (sum 1) -> [m]
    c = np.ascontiguousarray(np.asarray(centres, np.float64).T)
    return _weighted_mean_dist_soa(np.ascontiguousarray(p, np.float64), c[0], c[1], c[2],
                                   np.ascontiguousarray(weights, np.float64), 0.0)


def exact_mean_distance(p: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Reference: mean_{q in f} ||p_i - q|| for each row of p. O(|p| |f|) time, O(1) extra memory."""
    f = np.ascontiguousarray(f, np.float64)
    return _weighted_mean_dist(np.ascontiguousarray(p, np.float64), f, np.full(len(f), 1.0 / max(len(f), 1)))


def _flat(keys: np.ndarray) -> np.ndarray:
    """Integer voxel keys [k, 3] as one int64 each, x major: sorting them gives np.unique(axis=0)'s order,
    ~10x faster."""
    lo, top = col_bounds(keys)
    span = top - lo + 1
    return ((keys[:, 0] - lo[0]) * span[1] + (keys[:, 1] - lo[1])) * span[2] + (keys[:, 2] - lo[2])


class VoxelSummary:
    """Voxel-count summary of a point set for bounded-error mean distances (see module docstring)."""

    def __init__(self, cell: float, *, max_voxels: int = 4096):
        if not cell > 0:
            raise ValueError(f"voxel edge must be > 0, got {cell}")
        self.cell = float(cell)
        self.max_voxels = int(max_voxels)
        self.keys = np.empty((0, 3), np.int64)  # [k, 3] integer voxel coordinates
        self.counts = np.empty(0, np.float64)  # [k]
        self.err_sum = 0.0  # sum over points of ||q - v(q)||
        self.n = 0
        self.rounding = 0.0  # the last estimate's float32 rounding bound (module docstring)
        self._groups = None  # ((n, voxels, cell), arrays) of ``bounds``: valid while the summary is unchanged
        self.bracket_rounding = 0.0  # ``rounding`` as estimating the last ``bounds`` rows would set it

    @classmethod
    def for_points(cls, pts: np.ndarray, *, resolution: int = 64, max_voxels: int = 4096) -> "VoxelSummary":
        ext = float(np.max(col_ptp(pts))) if len(pts) else 1.0
        return cls(max(ext, 1e-6) / resolution, max_voxels=max_voxels)

    def centres(self) -> np.ndarray:
        return (self.keys + 0.5) * self.cell

    @property
    def bound(self) -> float:
        """The largest possible |estimate - exact| for the points of the last estimate: B (the voxels) plus
        that estimate's float32 rounding (module docstring)."""
        return (self.err_sum / self.n if self.n else 0.0) + self.rounding

    def add(self, pts: np.ndarray) -> None:
        pts = np.asarray(pts, np.float64)
        if len(pts) == 0:
            return
        keys = np.floor(pts / self.cell).astype(np.int64)
        self.err_sum += float(row_norm(pts - (keys + 0.5) * self.cell).sum())
        self._merge(keys, np.ones(len(pts)))
        self.n += len(pts)
        while len(self.keys) > self.max_voxels:
            self._coarsen()

    def _merge(self, keys: np.ndarray, counts: np.ndarray) -> None:
        allk = np.concatenate([self.keys, keys])
        flat = _flat(allk)
        old, new = flat[:len(self.keys)], flat[len(self.keys):]  # old: sorted unique (the held voxels)
        nk, first, inv = np.unique(new, return_index=True, return_inverse=True)
        nc = np.bincount(inv.ravel(), weights=counts, minlength=len(nk))
        at = np.searchsorted(old, nk)
        held = at < len(old)
        held[held] = old[at[held]] == nk[held]
        merged = self.counts.copy()
        np.add.at(merged, at[held], nc[held])  # a held voxel's count plus the new ones (integers: exact)
        fresh = ~held
        slots = at[fresh] + np.arange(fresh.sum())  # where the new voxels go in the merged sorted order
        total = len(old) + int(fresh.sum())
        is_new = np.zeros(total, bool)
        is_new[slots] = True
        out_k = np.empty((total, 3), np.int64)
        out_c = np.empty(total)
        out_k[~is_new], out_c[~is_new] = self.keys, merged
        out_k[is_new], out_c[is_new] = keys[first[fresh]], nc[fresh]
        self.keys, self.counts = out_k, out_c

    def _coarsen(self) -> None:
        old_centres = self.centres()
        self.cell *= 2.0
        new_keys = np.floor(old_centres / self.cell).astype(np.int64)
        moved = row_norm(old_centres - (new_keys + 0.5) * self.cell)
        self.err_sum += float((moved * self.counts).sum())  # triangle inequality again: still a bound
        counts = self.counts
        self.keys, self.counts = np.empty((0, 3), np.int64), np.empty(0, np.float64)
        self._merge(new_keys, counts)

    def touching(self, p: np.ndarray) -> np.ndarray:
        """bool [m]: whether each row of p [m, 3] lies in a voxel of the summary or one of its 26 neighbours
        (within about one voxel edge of the summarised points, whatever their mean distance)."""
        q = np.floor(np.asarray(p, np.float64) / self.cell)
        out = np.zeros(len(q), bool)
        if len(q) == 0 or len(self.keys) == 0:
            return out
        kmin, kmax = col_bounds(self.keys)
        ok = rows_all((q >= kmin - 1) & (q <= kmax + 1))  # NaN rows fail this too
        q = q[ok].astype(np.int64)
        span = kmax - kmin + 3  # keys and their neighbours, shifted by one: all coordinates in [0, span)

        def flat(k):
            k = k - (kmin - 1)
            return (k[:, 0] * span[1] + k[:, 1]) * span[2] + k[:, 2]

        held = np.sort(flat(self.keys))
        hit = np.zeros(len(q), bool)
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    f = flat(q + np.array([dx, dy, dz]))
                    at = np.minimum(np.searchsorted(held, f), len(held) - 1)
                    hit |= held[at] == f
        out[np.flatnonzero(ok)] = hit
        return out

    def _origin(self) -> np.ndarray:
        return (self.keys[0] + 0.5) * self.cell

    def _group_arrays(self):
        """float32 SoA of the groups relative to the origin: (x, y, z, w, a, b, r), and the largest |coordinate|
        of the voxel centres and the group centroids (module docstring)."""
        if self._groups is not None and self._groups[0] == (self.n, len(self.keys), self.cell):
            return self._groups[1]
        origin = self._origin()
        c = self.centres() - origin
        _, inv = np.unique(_flat(np.floor_divide(self.keys, GROUP)), return_inverse=True)
        inv = inv.ravel()
        g = int(inv.max()) + 1
        cnt = np.bincount(inv, weights=self.counts, minlength=g)
        cen = np.stack([np.bincount(inv, weights=self.counts * c[:, d], minlength=g) for d in range(3)], 1)
        cen /= cnt[:, None]
        dist = row_norm(c - cen[inv])
        a = np.bincount(inv, weights=self.counts * dist, minlength=g)
        b = np.bincount(inv, weights=self.counts * dist * dist, minlength=g) / 2
        r = np.zeros(g)
        np.maximum.at(r, inv, dist)
        f32 = lambda x: np.ascontiguousarray(x, np.float32)  # noqa: E731
        # rounded to float32 the group sums only grow; r rounded up keeps the second-order term a bound
        arrays = (f32(cen[:, 0]), f32(cen[:, 1]), f32(cen[:, 2]), f32(cnt / self.n),
                  f32(a / self.n * (1 + 4 * U32)), f32(b / self.n * (1 + 4 * U32)),
                  np.nextafter(f32(r), np.float32(np.inf)), max(float(np.abs(c).max()), float(np.abs(cen).max())))
        self._groups = ((self.n, len(self.keys), self.cell), arrays)
        return arrays

    def bounds(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) [m] float64 with lo <= ``estimate(p)`` <= hi row by row (module docstring): the groups'
        sums, widened by twice the float32 rounding of theirs and the estimate's. Rows with a NaN
        coordinate get NaN."""
        if self.n == 0:
            raise ValueError("mean distance to an empty set")
        gx, gy, gz, w, a, b, r, reach_c = self._group_arrays()
        q = np.asarray(p, np.float64) - self._origin()
        s, e = _bracket_soa(np.ascontiguousarray(q, np.float32), gx, gy, gz, w, a, b, r)
        reach = max(float(np.abs(q).max()) if len(q) else 0.0, reach_c)
        ks, kf = len(gx), len(self.keys)
        slack = 2.0 * ((ks + kf + 24) * U32 * (s + e) + 6 * np.sqrt(3) * U32 * reach)
        lo, hi = s - slack, s + e + slack
        top = float(np.nanmax(hi)) if len(hi) and not np.isnan(hi).all() else 0.0
        # what ``rounding`` would be after estimating these rows (their estimates are at most hi)
        self.bracket_rounding = (kf + 8) * U32 * top + 2 * np.sqrt(3) * U32 * reach
        return lo, hi

    def estimate(self, p: np.ndarray) -> np.ndarray:
        """d_est for each row of p [m, 3]; |d_est - exact| <= self.bound (which this call updates)."""
        if self.n == 0:
            raise ValueError("mean distance to an empty set")
        origin = self._origin()
        c = np.ascontiguousarray((self.centres() - origin).T, np.float32)
        q = np.asarray(p, np.float64) - origin
        d = _weighted_mean_dist_soa(np.ascontiguousarray(q, np.float32), c[0], c[1], c[2],
                                    (self.counts / self.n).astype(np.float32), np.float32(0.0))
        self.rounding = 0.0
        ok = np.isfinite(d)  # a NaN centre has a NaN estimate and no bound to give
        if ok.any():
            reach = max(float(np.abs(q[ok]).max()), float(np.abs(c).max()))
            self.rounding = (len(c[0]) + 8) * U32 * float(d[ok].max()) + 2 * np.sqrt(3) * U32 * reach
        return d
