"""One query against rendered views: segment -> lift (per view) | reduce: purity -> fuse -> cluster -> complete.

Stateless: the scene positions, the rendered views and a segmenter go in, instances come out. Rendering is
done once by the caller (qg_dist/query/views.py) and reused by every query of a batch.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from qg_dist.config import QueryConfig
from qg_dist.query.cluster import ClusterParams, multi_stage, multi_stage_all, single_hdbscan
from qg_dist.query.complete import complete_instance
from qg_dist.query.fusion import fuse_views
from qg_dist.query.checkpoint import ViewCandidates
from qg_dist.query.lift import Votes, merge_votes
from qg_dist.query.positions import as_positions
from qg_dist.query.views import RenderedView
from qg_dist.segment.base import SegView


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


def cluster_params(q: QueryConfig) -> ClusterParams:
    return ClusterParams(knn_k=q.knn_k, eps_quantile=q.eps_quantile, min_samples=q.min_samples,
                         split_factor=q.split_factor, min_sub_fraction=q.min_sub_fraction,
                         strict_quantile=q.strict_quantile, strict_min_samples=q.strict_min_samples,
                         view_quorum=q.view_quorum)


def _score(ids: np.ndarray, votes: Votes) -> float:
    total = votes.inside.sum()
    if total == 0:
        return 0.0
    return float(votes.inside[np.isin(votes.ids, ids)].sum() / total)


def view_candidates(views: list[RenderedView], masks: list[np.ndarray]) -> list[ViewCandidates]:
    """Per view, the Gaussians its mask's pixels vote for (and against): the lifting of Algorithm 1."""
    return [ViewCandidates.of_view(v, m) for v, m in zip(views, masks)]


def run_query(positions, views: list[RenderedView], text: str, segmenter, cfg: QueryConfig, *,
              multi: bool = False) -> QueryResult:
    """positions: the scene's centres, an [N, 3] array (row = input vertex id) or a positions source
    (ArrayPositions / StorePositions, qg_dist/query/positions.py: a store is read tile by tile)."""
    t = {}
    t0 = time.perf_counter()
    segs = segmenter.segment([SegView(v.name, v.rgb, v.camera, v.index) for v in views], text)
    t["segment"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cands = view_candidates(views, [s.mask for s in segs])
    t["lift"] = time.perf_counter() - t0
    return reduce_query(positions, text, cands, cfg, multi=multi, timings=t)


def reduce_query(positions, text: str, cands: list[ViewCandidates], cfg: QueryConfig, *, multi: bool = False,
                 timings: dict | None = None) -> QueryResult:
    """The reducer: purity -> temporal fusion -> clustering -> completion over one query's per-view
    candidates (computed now, or loaded from a RunCache by a resumed job: the result is the same)."""
    positions = as_positions(positions)
    t = dict(timings or {})
    t.setdefault("segment", 0.0)
    t0 = time.perf_counter()
    masks = [c.mask for c in cands]
    with_mask = [c.votes() for c in cands if c.has_mask]
    votes = merge_votes(with_mask)
    lifted = [vv.ids[vv.inside > 0] for vv in with_mask]
    raw = np.unique(np.concatenate(lifted)) if lifted else np.empty(0, np.int64)
    stages = {"lift": raw}
    if cfg.purity > 0 and len(raw):
        share = votes.inside / np.maximum(votes.inside + votes.outside, 1)
        pure = votes.ids[share >= cfg.purity]
        lifted = [p[np.isin(p, pure, assume_unique=True)] for p in lifted]
        stages["purity"] = np.unique(np.concatenate(lifted)) if lifted else raw[:0]
    t["lift"] = t.get("lift", 0.0) + time.perf_counter() - t0

    t0 = time.perf_counter()
    if cfg.fusion:
        fused = fuse_views([(p, positions.take(p)) for p in lifted], eta=cfg.eta, reject_cap=cfg.reject_cap,
                           max_voxels=cfg.max_voxels).ids
    else:
        fused = np.unique(np.concatenate(lifted)) if lifted else raw[:0]
    stages["fusion"] = fused
    t["fusion"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    pts = positions.take(fused).astype(np.float64)
    if len(fused) == 0:
        groups = []
    elif multi:
        groups = multi_stage_all(pts, cluster_params(cfg), min_size=cfg.multi_min_size,
                                 min_fraction=cfg.multi_min_fraction)
    elif cfg.cluster == "multi-stage":
        hits = None
        if cfg.phase1_select == "views":
            hits = [np.searchsorted(fused, p[np.isin(p, fused)]) for p in lifted]
        elif cfg.phase1_select != "size":
            raise ValueError(f"unknown phase1_select {cfg.phase1_select!r} (views, size)")
        groups = [multi_stage(pts, cluster_params(cfg), view_hits=hits)[0]]
    elif cfg.cluster == "hdbscan":
        groups = [single_hdbscan(pts, min_cluster_size=cfg.hdbscan_min_cluster_size)]
    elif cfg.cluster == "none":
        groups = [np.arange(len(fused))]
    else:
        raise ValueError(f"unknown cluster method {cfg.cluster!r} (multi-stage, hdbscan, none)")
    cores = [fused[g] for g in groups if len(g)]
    if cores:
        stages["cluster"] = np.unique(np.concatenate(cores))
    t["cluster"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    if cfg.completion:
        finals = [complete_instance(positions, c, votes, resolution=cfg.completion_resolution,
                                    dilate=cfg.completion_dilate, hull=cfg.completion_hull) for c in cores]
        if finals:
            stages["completion"] = np.unique(np.concatenate(finals))
    else:
        finals = [np.unique(c) for c in cores]
    t["completion"] = time.perf_counter() - t0

    scored = sorted(((_score(f, votes), f) for f in finals), key=lambda sf: (-sf[0], -len(sf[1])))
    inst = [Instance3D(r, f, s) for r, (s, f) in enumerate(scored)]
    return QueryResult(text, inst, len(with_mask), masks, t, stages, [c.index for c in cands])
