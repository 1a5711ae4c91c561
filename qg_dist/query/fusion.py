"""Temporal fusion of per-view candidate sets (DESIGN.md, method step 3).

Views are visited in order from a seed view (``fusion_order``: by default the view whose Gaussians other
views lift most, the paper's first view with ``query.fusion_seed = "first"``); F_0 = its P. For each p in P_t:
d(p) = mean_{q in F_{t-1}} ||x_p - x_q||, tau_t = eta * median_{p in P_t} d(p); p is kept when d(p) <= tau_t,
but at most ``reject_cap`` of P_t is ever rejected (the closest are kept then), and (``keep_touching``,
``query.fusion_touching``) a candidate within about a voxel edge of F_{t-1} is kept however far it lies
from F's mean; F_t = F_{t-1} U kept.
d(p) comes from ``VoxelSummary`` (bounded error, see qg_dist/query/mean_distance.py).

Most candidates are decided without their estimate: ``VoxelSummary.bounds`` brackets it at a fraction of
its cost, the bracket of the median brackets tau_t, and only a candidate whose bracket straddles tau_t's
needs its estimate (and, when some does, the candidates that can hold the median's rank, for tau_t itself).
The keep decisions are those of the estimates themselves (``decide="estimate"``, the reference): a row's
estimate does not depend on which other rows are estimated with it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from qg_dist.query.mean_distance import VoxelSummary
from qg_dist.util.radix import stable_argsort
from qg_dist.util.sorted_sets import dense_fits, in_sorted


@dataclass
class FusionResult:
    ids: np.ndarray  # [n] int64, sorted unique ids of F_final
    positions: np.ndarray  # [n, 3] float64, aligned with ids
    kept_per_view: list[int] = field(default_factory=list)  # |kept| for each view (|P_0| for the first)
    candidates_per_view: list[int] = field(default_factory=list)  # |P_t|
    distance_bound: float = 0.0  # largest error bound of the mean-distance estimates used


def fusion_order(lifted: list[np.ndarray], seed: str = "support") -> list[int]:
    """The order fusion visits the views in (indices into ``lifted``: per view, its sorted unique ids): the
    seed view first, then the others in their order. ``seed``: "first" (the paper: F_0 = P_0) or "support":
    the view with the most Gaussians that at least one other view lifts too (ties: the first). F_0 is what
    every later candidate is measured against, so a seed that shows a part of the object (a lamp's head
    seen from below, a sign's plate edge on) rejects the rest of it as far (up to the cap) in every later
    view; the view that most other views agree with shows the most of it. A segmenter's stray blob lifts
    Gaussians no other view lifts, so it adds nothing to its view's support."""
    if seed not in ("support", "first"):
        raise ValueError(f"unknown fusion seed {seed!r} (support, first)")
    n = len(lifted)
    if seed == "first" or n <= 1:
        return list(range(n))
    sizes = [len(p) for p in lifted]
    if sum(sizes) == 0:
        return list(range(n))
    ids = np.concatenate([np.asarray(p, np.int64) for p in lifted])
    if ids.min() >= 0 and dense_fits(int(ids.max()), len(ids)):
        views_of = np.bincount(ids)  # each id once per view (unique within a view)
        support = [int((views_of[np.asarray(p, np.int64)] >= 2).sum()) for p in lifted]
    else:
        uniq, count = np.unique(ids, return_counts=True)
        shared = uniq[count >= 2]
        support = [int(in_sorted(np.asarray(p, np.int64), shared).sum()) for p in lifted]
    first = int(np.argmax(support))  # argmax: the first of the ties
    return [first] + [i for i in range(n) if i != first]


BRACKET_MIN = 2048  # fewer candidates (or voxels) in a view: estimate them all


def _estimated_keep(summary: VoxelSummary, pos: np.ndarray, eta: float, min_keep: int) -> tuple[np.ndarray, float]:
    """keep [m] of one view by the estimates (the reference decision), and their error bound."""
    d = summary.estimate(pos)
    keep = d <= eta * np.median(d)
    if keep.sum() < min_keep:  # never reject more than the cap: keep the closest
        keep = np.zeros(len(pos), bool)
        keep[np.argsort(d, kind="stable")[:min_keep]] = True
    return keep, summary.bound


def _bracketed_keep(summary: VoxelSummary, pos: np.ndarray, eta: float, min_keep: int) -> tuple[np.ndarray, float]:
    """= ``_estimated_keep``, estimating only the candidates the brackets leave undecided (module docstring)."""
    m = len(pos)
    lo, hi = summary.bounds(pos)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        return _estimated_keep(summary, pos, eta, min_keep)
    tau_lo, tau_hi = eta * np.median(lo), eta * np.median(hi)  # the median is monotone: tau in [tau_lo, tau_hi]
    keep = hi <= tau_lo
    open_ = ~keep & (lo <= tau_hi)
    if open_.any():
        ranks = [m // 2] if m % 2 else [m // 2 - 1, m // 2]
        part_lo, part_hi = np.partition(lo, ranks), np.partition(hi, ranks)
        low, high = part_lo[ranks[0]], part_hi[ranks[-1]]  # every median rank's value is in [low, high]
        below = int((hi < low).sum())
        need = open_ | ((hi >= low) & (lo <= high))  # what can hold a median rank, and the undecided
        at = np.flatnonzero(need)
        d = summary.estimate(pos[at])
        inner = (hi[at] >= low) & (lo[at] <= high)
        mid = np.partition(d[inner], [r - below for r in ranks])[[r - below for r in ranks]]
        tau = eta * np.mean(mid)  # = eta * np.median(d): the same arithmetic
        keep[at[open_[at]]] = d[open_[at]] <= tau
    if keep.sum() < min_keep:  # the cap ranks every candidate: estimate them all
        return _estimated_keep(summary, pos, eta, min_keep)
    # the bound of estimating every row (the reference's): B plus the rounding of estimates up to hi
    return keep, summary.err_sum / summary.n + summary.bracket_rounding


def fuse_views(views: list[tuple[np.ndarray, np.ndarray]], *, eta: float = 1.5, reject_cap: float = 0.5,
               max_voxels: int = 4096, resolution: int = 64, decide: str = "bracket",
               keep_touching: bool = False) -> FusionResult:
    """``views``: per view (ids [m] int64 unique, positions [m, 3]) in visiting order. ``decide``:
    "bracket" (estimate only the candidates the brackets leave open) or "estimate" (every candidate: the
    reference); the same result. ``keep_touching``: also keep every candidate within about a voxel edge of
    F (``VoxelSummary.touching``): a candidate against what is fused is not an outlier, however far it lies
    from F's mean (the far end of a pole whose other end was fused first).

    Time O(sum_t |P_t| * max_voxels); memory O(|F| + max_voxels)."""
    if decide not in ("bracket", "estimate"):
        raise ValueError(f"unknown decide {decide!r} (bracket, estimate)")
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
            min_keep = int(np.ceil((1.0 - reject_cap) * len(ids)))
            bracket = decide == "bracket" and len(ids) >= BRACKET_MIN and len(summary.keys) >= 64
            keep, bound = (_bracketed_keep if bracket else _estimated_keep)(summary, pos, eta, min_keep)
            res.distance_bound = max(res.distance_bound, bound)
            if keep_touching and not keep.all():  # what lies against F is not far from it
                out = np.flatnonzero(~keep)
                keep[out[summary.touching(pos[out])]] = True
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
        order = stable_argsort(ids) if ids.min() >= 0 else np.argsort(ids)  # unique ids: any sort is this one
        res.ids, res.positions = ids[order], np.concatenate(f_pos)[order]
    return res
