"""Compiled 3-sigma half extents, and the per-tile statistics that use them.

``half_extents`` computes what ``tile.sigma3_half_extents`` computes (3 sqrt(diag(R S^2 R^T)) of each
Gaussian) without its [n, 3, 3] float64 temporaries, ~15x faster: an import evaluates it for every row
twice (kd extents, tile bounds). The variances ``exp(2 log s)`` come from numpy's vectorised ``exp`` and
the three products are summed in the order numpy's ``einsum`` sums them here, so on this numpy the values
are bit for bit those of the reference (tests/test_store_import.py compares them; elsewhere they may
differ in the last bit, which moves a bound by ~1e-16 relative and a float32 extent not at all).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from qg_dist.scene.model import GaussianScene
from qg_dist.store.tile import StatsAccumulator


@nb.njit(cache=True)
def _half_extents_kernel(var, quats, out):
    for i in range(var.shape[0]):
        w = np.float64(quats[i, 0])
        x = np.float64(quats[i, 1])
        y = np.float64(quats[i, 2])
        z = np.float64(quats[i, 3])
        nrm = np.sqrt(((w * w + x * x) + y * y) + z * z)
        w /= nrm
        x /= nrm
        y /= nrm
        z /= nrm
        r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        s0, s1, s2 = var[i, 0], var[i, 1], var[i, 2]
        out[i, 0] = 3.0 * np.sqrt(((r00 * r00) * s0 + (r02 * r02) * s2) + (r01 * r01) * s1)
        out[i, 1] = 3.0 * np.sqrt(((r10 * r10) * s0 + (r12 * r12) * s2) + (r11 * r11) * s1)
        out[i, 2] = 3.0 * np.sqrt(((r20 * r20) * s0 + (r22 * r22) * s2) + (r21 * r21) * s1)


def half_extents(log_scales: np.ndarray, quats: np.ndarray) -> np.ndarray:
    """[n, 3] float64 half widths of the axis-aligned box of each 3-sigma ellipsoid (``log_scales`` [n, 3],
    ``quats`` [n, 4] wxyz, any norm)."""
    n = len(log_scales)
    out = np.empty((n, 3), np.float64)
    if n:
        var = np.exp(2.0 * np.asarray(log_scales, np.float64))
        _half_extents_kernel(np.ascontiguousarray(var), np.ascontiguousarray(quats), out)
    return out


class FastStats(StatsAccumulator):
    """``StatsAccumulator`` with the compiled half extents (same arithmetic otherwise)."""

    def add_sorted(self, tiles: np.ndarray, starts: np.ndarray, block: GaussianScene) -> None:
        pos = block.positions.astype(np.float64)
        half = half_extents(block.scales, block.quats)
        smax = np.exp(block.scales.max(axis=1).astype(np.float64))
        red = lambda f, x: f.reduceat(x, starts, axis=0)  # noqa: E731
        lo, hi = red(np.minimum, pos), red(np.maximum, pos)
        np.minimum.at(self.centre_lo, tiles, lo)
        np.maximum.at(self.centre_hi, tiles, hi)
        np.minimum.at(self.bounds_lo, tiles, red(np.minimum, pos - half))
        np.maximum.at(self.bounds_hi, tiles, red(np.maximum, pos + half))
        ms = red(np.maximum, smax)
        np.maximum.at(self.max_scale, tiles, ms)
        np.minimum.at(self.draw_lo, tiles, lo)
        np.maximum.at(self.draw_hi, tiles, hi)
        np.maximum.at(self.draw_max_scale, tiles, ms)
