"""Segment and lift: every (query, view) pair's candidates, from the run cache or made from a view.

    lifter = Lifter(segmenter, run_cache, seg_key)
    todo = lifter.load(texts, cams, indices, cands)       # what the cache has goes into cands
    lifter.lift(texts, views, cands, secs)                # segment each view for each query, lift, persist

The per-view totals (what a view shows whatever the query) are made once per view and kept.
"""

from __future__ import annotations

import time

from qg_dist.cameras.model import Camera
from qg_dist.query.candidates import ViewCandidates, ViewTotals
from qg_dist.query.views import RenderedView
from qg_dist.run.cache import RunCache
from qg_dist.segment.base import SegView


class Lifter:
    def __init__(self, segmenter, run_cache: RunCache | None, seg_key: str):
        self.segmenter = segmenter
        self.run_cache = run_cache
        self.seg_key = seg_key
        self.totals: dict[int, ViewTotals] = {}  # camera index -> ViewTotals

    def load(self, texts: list[str], cams: list[Camera], indices: list[int], cands: dict) -> list[int]:
        """Load what the run cache holds for ``texts`` into ``cands``; return the views still missing a query."""
        rc, todo = self.run_cache, []
        for i in indices:
            cam = cams[i]
            if rc is None or not all(rc.has_candidates(self.seg_key, q, cam) for q in texts):
                todo.append(i)
                continue
            totals = self.totals.get(i) or rc.totals(cam)
            got = None if totals is None else [rc.candidates(self.seg_key, q, i, cam, totals) for q in texts]
            if got is None or any(g is None for g in got):
                todo.append(i)
                continue
            self.totals[i] = totals
            for q, g in zip(texts, got):
                cands[(q, i)] = g
        return todo

    def _totals(self, v: RenderedView) -> ViewTotals:
        if v.index not in self.totals:
            self.totals[v.index] = ViewTotals.of_view(v)
            if self.run_cache is not None:
                self.run_cache.put_totals(v.camera, self.totals[v.index])
        return self.totals[v.index]

    def lift(self, texts: list[str], views: list[RenderedView], cands: dict, secs: dict) -> None:
        """Segment ``views`` for every query and lift each mask to its (query, view) candidates."""
        sv = [SegView(v.name, v.rgb, v.camera, v.index) for v in views]
        for v in views:
            self._totals(v)
        for q in texts:
            t0 = time.perf_counter()
            masks = [r.mask for r in self.segmenter.segment(sv, q)]
            t1 = time.perf_counter()
            for v, m in zip(views, masks):
                c = ViewCandidates.of_view(v, m, self.totals[v.index])
                cands[(q, v.index)] = c
                if self.run_cache is not None:
                    self.run_cache.put_candidates(self.seg_key, q, v.camera, c)
            secs["segment"] += t1 - t0
            secs["lift"] += time.perf_counter() - t1
