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
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(parallel=True, cache=True, fastmath={"reassoc", "contract"})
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


def _weighted_mean_dist(p, centres, weights):  # p [m,3], centres [k,3], weights [k] (sum 1) -> [m]
    c = np.ascontiguousarray(np.asarray(centres, np.float64).T)
    return _weighted_mean_dist_soa(np.ascontiguousarray(p, np.float64), c[0], c[1], c[2],
                                   np.ascontiguousarray(weights, np.float64), 0.0)


def exact_mean_distance(p: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Reference: mean_{q in f} ||p_i - q|| for each row of p. O(|p| |f|) time, O(1) extra memory."""
    f = np.ascontiguousarray(f, np.float64)
    return _weighted_mean_dist(np.ascontiguousarray(p, np.float64), f, np.full(len(f), 1.0 / max(len(f), 1)))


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

    @classmethod
    def for_points(cls, pts: np.ndarray, *, resolution: int = 64, max_voxels: int = 4096) -> "VoxelSummary":
        ext = float(np.max(np.ptp(pts, axis=0))) if len(pts) else 1.0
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
        self.err_sum += float(np.linalg.norm(pts - (keys + 0.5) * self.cell, axis=1).sum())
        self._merge(keys, np.ones(len(pts)))
        self.n += len(pts)
        while len(self.keys) > self.max_voxels:
            self._coarsen()

    def _merge(self, keys: np.ndarray, counts: np.ndarray) -> None:
        allk = np.concatenate([self.keys, keys])
        allc = np.concatenate([self.counts, counts])
        # rows as one int64 each, x major: the same sorted order as np.unique(axis=0), ~10x faster
        lo = allk.min(axis=0)
        span = allk.max(axis=0) - lo + 1
        flat = ((allk[:, 0] - lo[0]) * span[1] + (allk[:, 1] - lo[1])) * span[2] + (allk[:, 2] - lo[2])
        uniq, first, inv = np.unique(flat, return_index=True, return_inverse=True)
        self.keys = allk[first]
        self.counts = np.bincount(inv.ravel(), weights=allc, minlength=len(uniq))

    def _coarsen(self) -> None:
        old_centres = self.centres()
        self.cell *= 2.0
        new_keys = np.floor(old_centres / self.cell).astype(np.int64)
        moved = np.linalg.norm(old_centres - (new_keys + 0.5) * self.cell, axis=1)
        self.err_sum += float((moved * self.counts).sum())  # triangle inequality again: still a bound
        counts = self.counts
        self.keys, self.counts = np.empty((0, 3), np.int64), np.empty(0, np.float64)
        self._merge(new_keys, counts)

    def estimate(self, p: np.ndarray) -> np.ndarray:
        """d_est for each row of p [m, 3]; |d_est - exact| <= self.bound (which this call updates)."""
        if self.n == 0:
            raise ValueError("mean distance to an empty set")
        origin = (self.keys[0] + 0.5) * self.cell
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
