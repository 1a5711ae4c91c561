"""The reducer of one query: per-view candidates -> purity -> temporal fusion -> clustering -> mask
consistency -> completion (what completion adds must be mask-consistent too).

Stateless: the scene's positions and the query's candidates in each view (qg_dist/query/candidates.py:
the Gaussians its masks' pixels vote for, made by the query run, qg_dist/run) go in, instances come out.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field

import numpy as np

from qg_dist.cameras.up import up_from_cameras
from qg_dist.config import QueryConfig
from qg_dist.query.cluster import (ClusterParams, multi_stage, multi_stage_all, phase1_all, single_hdbscan, split_views,
                                   tighten_in_views, tighten_one)
from qg_dist.query.complete import complete_instance
from qg_dist.query.consistency import GroupCovering, consistency, consistent, covering, covering_many
from qg_dist.query.candidates import ViewCandidates
from qg_dist.query.fusion import fuse_views, fusion_order
from qg_dist.query.lift import Votes, merge_votes
from qg_dist.query.mask_parts import lifted_parts
from qg_dist.query.positions import as_positions
from qg_dist.util.sorted_sets import IdTable, in_sorted, sorted_unique, union_sorted
from qg_dist.util.threads import thread_map


@dataclass
class Instance3D:
    rank: int
    ids: np.ndarray  # [n] int64 sorted, input vertex order
    score: float  # share of all mask pixels won by the instance's Gaussians

    def centroid(self, positions) -> np.ndarray:
        """positions: an [N, 3] array or a positions source (qg_dist/query/positions.py)."""
        return as_positions(positions).take(self.ids).astype(np.float64).mean(axis=0)


@dataclass
class QueryResult:
    query: str
    instances: list[Instance3D]
    views_used: int  # views whose mask was non-empty
    masks: list[np.ndarray]  # [H, W] bool per query view (after degradation)
    timings: dict[str, float] = field(default_factory=dict)  # seconds per stage
    stage_ids: dict[str, np.ndarray] = field(default_factory=dict)  # ids after each stage (for measurement)
    view_indices: list[int] = field(default_factory=list)  # camera index of each entry of masks


def _score(ids: np.ndarray, votes: Votes) -> float:
    """The share of all mask pixels the Gaussians ``ids`` (sorted, unique) win."""
    total = votes.inside.sum()
    if total == 0:
        return 0.0
    ids = ids[in_sorted(ids, votes.ids)]
    return float(votes.inside[np.searchsorted(votes.ids, ids)].sum() / total)  # in votes order, as np.isin


@contextlib.contextmanager
def _timed(t: dict, stage: str):
    t0 = time.perf_counter()
    yield
    t[stage] = t.get(stage, 0.0) + time.perf_counter() - t0


@dataclass
class Evidence:
    """One query's lifted evidence over its views: the votes summed over views with a mask, per such view
    the Gaussians it lifts (after the purity filter when on), and the masks for the consistency stage."""

    votes: Votes
    lifted: list[np.ndarray]  # per view with a mask: sorted ids [m] int64
    views_used: int
    masks: list  # per view with a mask: consistency.ViewMask
    cameras: list = field(default_factory=list)  # every query view's camera, with a mask or not

    def showing(self, core: np.ndarray) -> list:
        """The views with a mask that show the instance ``core`` (consistency.covering)."""
        return covering(self.masks, core)

    def showing_many(self, cores: list[np.ndarray]) -> list[list]:
        """``[showing(c) for c in cores]`` for disjoint cores, in one pass over the views."""
        return covering_many(self.masks, cores)

    def hull_for(self, core: np.ndarray, cfg, views: list | None = None) -> str:
        """The completion hull of instance ``core``: cfg.completion_hull, where ``auto`` is the oriented box
        when at most cfg.completion_few_views views show it (few views see one side of it: the convex hull
        of what they win is a shell's cap, the box closes the unseen side) and the convex hull otherwise
        (views all around sample the whole surface; a box would take in what dilated masks leak). ``views``:
        ``showing(core)`` when the caller has it."""
        if cfg.completion_hull != "auto":
            return cfg.completion_hull
        views = self.showing(core) if views is None else views
        return "box" if len(views) <= cfg.completion_few_views else "convex"

    def up(self) -> np.ndarray | None:
        """The world up from the cameras of every query view (cameras/up.py; those of the views with a mask
        when none is known), None without any. Not only the views that mask this instance: one oblique
        camera, or a few facing the same way, give the up only as their own tilted image up (aerial views
        pitched 45 degrees down tilt a roof's support column 45 degrees), while the query's views together
        fix it."""
        cams = self.cameras or [m.camera for m in self.masks if m.camera is not None]
        return up_from_cameras(cams) if cams else None

    def consistent(self, positions, ids: np.ndarray, core: np.ndarray, threshold: float,
                   views: list | None = None, *, occlusion: bool = False) -> np.ndarray:
        """The ``ids`` whose centres project into enough of the masks of the views that show the instance
        ``core`` (all of them when off). ``views``: ``showing(core)`` when the caller has it. ``occlusion``:
        the views' occlusion test (consistency.py) on."""
        if threshold <= 0 or len(ids) == 0:
            return ids
        views = self.showing(core) if views is None else views
        return ids[consistent(ids, positions.take(ids), views, threshold, occlusion=occlusion)]


def lift(cands: list[ViewCandidates], purity: float, stages: dict, depth_margin: float | None = None) -> Evidence:
    """Algorithm 1 over the views, then the purity filter: drop Gaussians winning less than ``purity`` of
    their pixels inside the masks (``stages``: ids after lifting and after purity). ``depth_margin``: the
    masks' occlusion test for the consistency stage (ViewCandidates.view_mask), None for none."""
    views = [c for c in cands if c.has_mask]
    per_view = thread_map(lambda c: (c.votes(), c.view_mask(depth_margin)), views)  # each view on its own
    with_mask = [v for v, _ in per_view]
    votes = merge_votes(with_mask)
    lifted = [vv.ids[vv.inside > 0] for vv in with_mask]
    raw = union_sorted(lifted)
    stages["lift"] = raw
    if purity > 0 and len(raw):
        share = votes.inside / np.maximum(votes.inside + votes.outside, 1)
        pure = IdTable(votes.ids[share >= purity], expected_lookups=sum(len(p) for p in lifted))
        lifted = [p[pure.contains(p)] for p in lifted]
        stages["purity"] = union_sorted(lifted)
    return Evidence(votes, lifted, len(with_mask), [m for _, m in per_view],
                    [c.camera for c in cands if c.camera is not None])


def fuse(positions, lifted: list[np.ndarray], cfg: QueryConfig, multi: bool = False) -> np.ndarray:
    """Temporal fusion over the views (or their union when off, and for a category query unless
    ``multi_fusion``): sorted ids. The views in their order, from the seed view (``fusion_seed``,
    qg_dist/query/fusion.py)."""
    if not cfg.fusion or (multi and not cfg.multi_fusion):
        return union_sorted(lifted)
    order = fusion_order(lifted, cfg.fusion_seed)
    return fuse_views([(lifted[i], positions.take(lifted[i])) for i in order], eta=cfg.eta,
                      reject_cap=cfg.reject_cap, max_voxels=cfg.max_voxels, keep_touching=cfg.fusion_touching).ids


def cluster(positions, fused: np.ndarray, lifted: list[np.ndarray], cfg: QueryConfig, multi: bool,
            masks: list | None = None) -> list[np.ndarray]:
    """The instances' cores (ids) among the fused candidates: one for a query, every one for ``multi``.
    ``masks``: per view of ``lifted``, its consistency.ViewMask (what it shows: cfg.visible_support; its
    mask: cfg.mask_join and cfg.hull_join)."""
    if len(fused) == 0:
        return []
    pts = positions.take(fused).astype(np.float64)
    if multi:
        hits, seen = _multi_views(fused, lifted, masks, cfg)
        groups = multi_stage_all(pts, ClusterParams.of(cfg), min_size=cfg.multi_min_size,
                                 min_fraction=cfg.multi_min_fraction, view_hits=hits, view_seen=seen,
                                 parts=cfg.multi_parts)
    elif cfg.cluster == "multi-stage":
        hits = seen = parts = hull = None
        if cfg.phase1_select == "views":  # per view, the indices into fused of what it lifts (and shows)
            shows = [m.visible for m in masks] if (cfg.visible_support and masks is not None) else []
            both = _indices_into(fused, [*lifted, *shows])
            hits = both[:len(lifted)]
            seen = both[len(lifted):] if shows else None
            if cfg.mask_join and seen is not None and masks is not None:
                parts = lifted_parts(masks, pts, hits)
            if cfg.hull_join and seen is not None and masks is not None:
                def hull(core):  # -> the consistency scores of fused[idx] in the views that show fused[core]
                    views = covering(masks, fused[core])
                    return lambda idx: consistency(fused[idx], pts[idx], views)
        groups = [multi_stage(pts, ClusterParams.of(cfg), view_hits=hits, view_seen=seen, view_parts=parts,
                              hull=hull)[0]]
    elif cfg.cluster == "hdbscan":
        groups = [single_hdbscan(pts, min_cluster_size=cfg.hdbscan_min_cluster_size)]
    else:  # "none"
        groups = [np.arange(len(fused))]
    return [fused[g] for g in groups if len(g)]


def _multi_views(fused: np.ndarray, lifted: list[np.ndarray], masks: list | None,
                 cfg: QueryConfig) -> tuple[list | None, list | None]:
    """A category query's views as indices into ``fused``: (per view, what it lifts; what it shows), or
    (None, None) where ``multi_support`` is off (or no view's mask is known): phase 1 then keeps the
    clusters by size and phases 2-3 pick by shape (cluster.py)."""
    if not (cfg.multi_support and masks is not None and len(masks) == len(lifted)):
        return None, None
    both = _indices_into(fused, [*lifted, *[m.visible for m in masks]])
    return both[:len(lifted)], both[len(lifted):]


def _indices_into(fused: np.ndarray, id_sets: list[np.ndarray]) -> list[np.ndarray]:
    """Per sorted id set, the sorted int64 indices into ``fused`` (sorted, unique) of its ids in it (those
    not in it left out): the views' hits and visibility as the clustering takes them."""
    table = IdTable.numbering(fused, expected_lookups=sum(len(v) for v in id_sets))
    out = []
    for ids in id_sets:
        k = table.lookup(ids)
        out.append(k[k >= 0].astype(np.int64))
    return out


def complete(positions, cores: list[np.ndarray], ev: Evidence, cfg: QueryConfig) -> list[np.ndarray]:
    """Recall completion of each core (or the cores as sorted sets when off): what it adds must also be
    consistent with the masks. A core of at most ``min_samples`` Gaussians is kept as it is: clustering
    returns so few points unjudged, and a hull over them is a guess (three Gaussians of a 5-pixel mask, one
    of them far behind the object, boxed a third of a city)."""
    if not cfg.completion:
        return [sorted_unique(c) for c in cores]
    world_up = _completion_up(ev, cfg)  # once: the views' cameras
    cores = [sorted_unique(c) for c in cores]
    big = [c for c in cores if len(c) > cfg.min_samples]
    shown = iter(ev.showing_many(big))  # once per core: the hull choice and the consistency of what it adds
    jobs = [(c, next(shown) if len(c) > cfg.min_samples else None) for c in cores]
    return thread_map(lambda job: _complete_one(positions, job[0], job[1], ev, cfg, world_up), jobs,
                      cost=lambda job: len(job[0]))  # the instances side by side


def _completion_up(ev: Evidence, cfg: QueryConfig) -> np.ndarray | None:
    return ev.up() if (cfg.completion and (cfg.completion_support or cfg.completion_under)) else None


def _complete_one(positions, c: np.ndarray, views: list | None, ev: Evidence, cfg: QueryConfig,
                  world_up: np.ndarray | None) -> np.ndarray:
    """Completion of one sorted core given the views showing it (None: a core of at most min_samples, kept)."""
    if views is None:
        return c
    hull = ev.hull_for(c, cfg, views)
    if hull == "box":
        up, support = (world_up if cfg.completion_support else None), "column"
    else:
        up, support = (world_up if cfg.completion_under else None), "under"
    full = complete_instance(positions, c, ev.votes, resolution=cfg.completion_resolution,
                             dilate=cfg.completion_dilate, hull=hull, support_up=up, support=support,
                             ground_cut=cfg.completion_ground_cut, column_doublings=cfg.completion_column_doublings,
                             column_widen=cfg.completion_column_widen)
    added = full[~in_sorted(full, c)]  # = np.setdiff1d(full, c): both sorted, unique
    occlusion = cfg.occlusion_votes == "all" or (cfg.occlusion_votes == "few-views" and hull == "box")
    return union_sorted([c, ev.consistent(positions, added, c, cfg.consistency, views, occlusion=occlusion)])


_INSTANCE_STAGES = ("cluster", "consistency", "completion")


def _category(positions, fused: np.ndarray, ev: Evidence, cfg: QueryConfig, t: dict,
              stages: dict) -> list[np.ndarray]:
    """A category query's instances: phase 1 of the clustering over all fused candidates, then each
    phase-1 cluster's own chain (phases 2-3, mask consistency, completion) as one job on the threads
    (util/threads.py), so no instance waits for the slowest of a stage before its next one. The same
    instances, in the same order, as the stage-by-stage path (cluster -> consistency -> completion over
    all): each step of an instance depends only on that instance (``covering_many`` = ``covering`` per
    core). The per-instance stages overlap, so their wall time is reported split in proportion to the time
    the jobs spent in each."""
    if len(fused) == 0:
        return []
    t0 = time.perf_counter()
    pts = positions.take(fused).astype(np.float64)
    params = ClusterParams.of(cfg)
    view_hits, view_seen = _multi_views(fused, ev.lifted, ev.masks, cfg)
    eps1, members = phase1_all(pts, params, min_size=cfg.multi_min_size, min_fraction=cfg.multi_min_fraction,
                               view_hits=view_hits, view_seen=view_seen, parts=cfg.multi_parts)
    by_views = view_hits is not None and eps1 > 0
    if by_views:  # each cluster's share of every view, numbered within it: split once
        hits, seen = split_views(members, len(fused), view_hits), split_views(members, len(fused), view_seen)
    world_up = _completion_up(ev, cfg)
    shows = GroupCovering(ev.masks, [fused[m] for m in members])  # each view's mask Gaussians split once
    t1 = time.perf_counter()

    def chain(job):
        k, c1 = job
        spent = dict.fromkeys(_INSTANCE_STAGES, 0.0)
        s0 = time.perf_counter()
        if by_views:
            core = fused[tighten_in_views(pts, c1, eps1, params, hits[k], seen[k])]
        else:
            core = fused[tighten_one(pts, c1, eps1, params)]  # fused is sorted: so is core
        s1 = time.perf_counter()
        kept = core
        if len(core) and cfg.consistency > 0:
            kept = ev.consistent(positions, core, core, cfg.consistency, shows.covering(k, core))
        s2 = time.perf_counter()
        final = None
        if len(kept):
            if not cfg.completion:
                final = kept
            else:
                views = shows.covering(k, kept) if len(kept) > cfg.min_samples else None
                final = _complete_one(positions, kept, views, ev, cfg, world_up)
        s3 = time.perf_counter()
        spent.update(cluster=s1 - s0, consistency=s2 - s1, completion=s3 - s2)
        return core, kept, final, spent

    done = [r for r in thread_map(chain, list(enumerate(members)), cost=lambda j: len(j[1])) if len(r[0])]
    done.sort(key=lambda r: len(r[0]), reverse=True)  # stable: = multi_stage_all's order
    wall = time.perf_counter() - t1
    spent = {k: sum(r[3][k] for r in done) for k in _INSTANCE_STAGES}
    total = sum(spent.values())
    for k in _INSTANCE_STAGES:
        t[k] = t.get(k, 0.0) + (wall * spent[k] / total if total > 0 else 0.0)
    t["cluster"] += t1 - t0
    for name, j in (("cluster", 0), ("consistency", 1)):
        got = [r[j] for r in done if len(r[j])]
        if got:
            stages[name] = union_sorted(got)
    finals = [r[2] for r in done if r[2] is not None]
    if finals and cfg.completion:
        stages["completion"] = union_sorted(finals)
    return finals


def _by_stage(positions, fused: np.ndarray, ev: Evidence, cfg: QueryConfig, t: dict, stages: dict,
              multi: bool) -> list[np.ndarray]:
    """A query's instances stage by stage: clustering -> mask consistency -> completion, each over all of
    them (a category query's reference: ``reduce_query(..., category="stages")``)."""
    with _timed(t, "cluster"):
        cores = cluster(positions, fused, ev.lifted, cfg, multi, ev.masks)
        if cores:
            stages["cluster"] = union_sorted(cores)
    with _timed(t, "consistency"):
        shown = ev.showing_many(cores) if cfg.consistency > 0 else [None] * len(cores)
        kept = thread_map(lambda cv: ev.consistent(positions, cv[0], cv[0], cfg.consistency, cv[1]),
                          list(zip(cores, shown)), cost=lambda cv: len(cv[0]))
        cores = [k for k in kept if len(k)]
        if cores:
            stages["consistency"] = union_sorted(cores)
    with _timed(t, "completion"):
        finals = complete(positions, cores, ev, cfg)
        if finals and cfg.completion:
            stages["completion"] = union_sorted(finals)
    return finals


def reduce_query(positions, text: str, cands: list[ViewCandidates], cfg: QueryConfig, *, multi: bool = False,
                 timings: dict | None = None, category: str = "chains") -> QueryResult:
    """The reducer: purity -> temporal fusion -> clustering -> completion over one query's per-view
    candidates (computed now, or loaded from a RunCache by a resumed job: the result is the same).
    ``timings`` (seconds per stage so far) are carried into the result's. ``category`` (with ``multi``):
    "chains" (each instance's stages one job on the threads, ``_category``) or "stages" (each stage over
    all instances: the reference); the same instances."""
    if category not in ("chains", "stages"):
        raise ValueError(f"unknown category {category!r} (chains, stages)")
    positions = as_positions(positions)
    t = dict(timings or {})
    t.setdefault("segment", 0.0)
    stages: dict[str, np.ndarray] = {}
    with _timed(t, "lift"):
        ev = lift(cands, cfg.purity, stages, cfg.occlusion_margin if cfg.occlusion_votes != "off" else None)
    with _timed(t, "fusion"):
        stages["fusion"] = fused = fuse(positions, ev.lifted, cfg, multi)
    if multi and category == "chains":
        finals = _category(positions, fused, ev, cfg, t, stages)
    else:
        finals = _by_stage(positions, fused, ev, cfg, t, stages, multi)
    scores = thread_map(lambda f: _score(f, ev.votes), finals, cost=len)  # the instances side by side
    scored = sorted(zip(scores, finals), key=lambda sf: (-sf[0], -len(sf[1])))
    inst = [Instance3D(r, f, s) for r, (s, f) in enumerate(scored)]
    return QueryResult(text, inst, ev.views_used, [c.mask for c in cands], t, stages, [c.index for c in cands])
