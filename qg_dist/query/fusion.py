"""Temporal fusion of per-view candidate sets (DESIGN.md, method step 3).

Views are visited in order; F_0 = P_0 (the first non-empty view). For each p in P_t:
d(p) = mean_{q in F_{t-1}} ||x_p - x_q||, tau_t = eta * median_{p in P_t} d(p); p is kept when d(p) <= tau_t,
but at most ``reject_cap`` of P_t is ever rejected (the closest are kept then); F_t = F_{t-1} U kept.
d(p) comes from ``VoxelSummary`` (bounded error, see qg_dist/query/mean_distance.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from qg_dist.query.mean_distance import VoxelSummary
from qg_dist.util.sorted_sets import dense_fits, in_sorted


@dataclass
class FusionResult:
    ids: np.ndarray  # [n] int64, sorted unique ids of F_final
    positions: np.ndarray  # [n, 3] float64, aligned with ids
    kept_per_view: list[int] = field(default_factory=list)  # |kept| for each view (|P_0| for the first)
    candidates_per_view: list[int] = field(default_factory=list)  # |P_t|
    distance_bound: float = 0.0  # largest error bound of the mean-distance estimates used


def fuse_views(views: list[tuple[np.ndarray, np.ndarray]], *, eta: float = 1.5, reject_cap: float = 0.5,
               max_voxels: int = 4096, resolution: int = 64) -> FusionResult:
    """``views``: per view (ids [m] int64 unique, positions [m, 3]) in visiting order.

    Time O(sum_t |P_t| * max_voxels); memory O(|F| + max_voxels)."""
    if not 0.0 <= reject_cap <= 1.0:
        raise ValueError(f"reject_cap must be in [0, 1], got {reject_cap}")
    if eta <= 0:
        raise ValueError(f"eta must be > 0, got {eta}")
    f_ids: list[np.ndarray] = []
    f_pos: list[np.ndarray] = []
    seen = np.empty(0, np.int64)
    tops = [int(np.max(ids)) for ids, _ in views if len(ids)]
    flags = None  # F as a flag per id when the ids allow (util/sorted_sets.dense_fits), else sorted ids
    if tops and min(int(np.min(ids)) for ids, _ in views if len(ids)) >= 0 \
            and dense_fits(max(tops), sum(len(ids) for ids, _ in views)):
        flags = np.zeros(max(tops) + 1, bool)
    summary: VoxelSummary | None = None
    res = FusionResult(np.empty(0, np.int64), np.empty((0, 3)))
    for ids, pos in views:
        ids = np.asarray(ids, np.int64)
        pos = np.asarray(pos, np.float64)
        res.candidates_per_view.append(len(ids))
        if len(ids) == 0:
            res.kept_per_view.append(0)
            continue
        if summary is None:
            summary = VoxelSummary.for_points(pos, resolution=resolution, max_voxels=max_voxels)
            keep = np.ones(len(ids), bool)
        else:
            d = summary.estimate(pos)
            res.distance_bound = max(res.distance_bound, summary.bound)
            keep = d <= eta * np.median(d)
            min_keep = int(np.ceil((1.0 - reject_cap) * len(ids)))
            if keep.sum() < min_keep:  # never reject more than the cap: keep the closest
                keep = np.zeros(len(ids), bool)
                keep[np.argsort(d, kind="stable")[:min_keep]] = True
        res.kept_per_view.append(int(keep.sum()))
        new = keep & ~(flags[ids] if flags is not None else in_sorted(ids, seen))
        if new.any():
            f_ids.append(ids[new])
            f_pos.append(pos[new])
            summary.add(pos[new])
            if flags is not None:
                flags[ids[new]] = True
            else:  # disjoint sorted runs: the stable sort merges them in linear time (= np.union1d)
                seen = np.sort(np.concatenate([seen, np.sort(ids[new])]), kind="stable")
    if f_ids:
        ids = np.concatenate(f_ids)
        order = np.argsort(ids)
        res.ids, res.positions = ids[order], np.concatenate(f_pos)[order]
    return res
