"""Segment and lift: every (query, view) pair's candidates, from the run cache or made from a view.

    lifter = Lifter(segmenter, run_cache, seg_key)
    todo = lifter.load(texts, cams, indices, cands)       # what the cache has goes into cands
    lifter.lift(texts, views, cands, secs)                # segment each view for each query, lift, persist

The per-view totals (what a view shows whatever the query) are made once per view and kept.
"""

from __future__ import annotations

import time

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.query.candidates import ViewCandidates, ViewTotals, winner_depth
from qg_dist.query.lift import auto_band
from qg_dist.query.views import RenderedView
from qg_dist.run.cache import RunCache
from qg_dist.run.fastlift import candidates_of_mask
from qg_dist.segment.base import SegView
from qg_dist.util.images import to_uint8
from qg_dist.util.threads import thread_map

THREADED_LIFT_PIXELS = 1 << 18  # mask pixels of one query over a view batch from which its views go on threads


class Lifter:
    """``band``: the masks' boundary band in pixels (-1: ``auto_band`` of each view's size). ``positions``:
    the scene's centres, for each view's winner depth (ViewTotals.depth; None: no depth)."""

    def __init__(self, segmenter, run_cache: RunCache | None, seg_key: str, *, band: int = -1, positions=None):
        self.segmenter = segmenter
        self.run_cache = run_cache
        self.band = int(band)
        self.positions = positions
        self.seg_key = f"{seg_key}:band{self.band}"  # the band is part of what a candidate holds
        self.totals: dict[int, ViewTotals] = {}  # camera index -> ViewTotals

    def load(self, texts: list[str], cams: list[Camera], indices: list[int], cands: dict) -> list[int]:
        """Load what the run cache holds for ``texts`` into ``cands``; return the views still missing a query."""
        rc, todo = self.run_cache, []
        for i in indices:
            cam = cams[i]
            if rc is None or not all(rc.has_candidates(self.seg_key, q, cam) for q in texts):
                todo.append(i)
                continue
            totals = self.totals.get(i) or rc.totals(cam)  # without its depth (an earlier version): see with_depth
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
            self.totals[v.index] = ViewTotals.of_view(v, self.positions)
            if self.run_cache is not None:
                self.run_cache.put_totals(v.camera, self.totals[v.index])
        return self.totals[v.index]

    def with_depth(self, v: RenderedView) -> ViewTotals:
        """View ``v``'s totals with their winner depth: made now (and kept in the run cache) when the totals
        came from an entry without it (a version before the depth was kept). Its candidates stay as they were:
        the depth needs only the view, not the masks."""
        t = self.totals[v.index]
        if t.depth is None and self.positions is not None:
            t.depth = winner_depth(v, self.positions)  # in place: the candidates hold this object
            if self.run_cache is not None:
                self.run_cache.put_totals(v.camera, t)
        return t

    def segviews(self, views: list[RenderedView]) -> list[SegView]:
        """What the segmenter sees of ``views``: the image as the run cache keeps it (8-bit), so a fresh
        render and a cached one segment alike."""
        return [SegView(v.name, to_uint8(v.rgb).astype(np.float32) / np.float32(255.0), v.camera, v.index)
                for v in views]

    def candidates_of(self, v: RenderedView, mask: np.ndarray, band: int) -> ViewCandidates:
        """One (query, view) pair's candidates: ``ViewCandidates.of_view``, computed on the mask's box
        (run/fastlift.py; an empty mask costs nothing)."""
        return candidates_of_mask(v, mask, self.totals[v.index], band=band)

    def keep(self, text: str, v: RenderedView, c: ViewCandidates) -> None:
        """Keep a pair's candidates for later runs (here: the run cache)."""
        if self.run_cache is not None:
            self.run_cache.put_candidates(self.seg_key, text, v.camera, c)

    def lift(self, texts: list[str], views: list[RenderedView], cands: dict, secs: dict) -> None:
        """Segment ``views`` for every query and lift each mask to its (query, view) candidates."""
        sv = self.segviews(views)
        for v in views:
            self._totals(v)
        for q in texts:
            t0 = time.perf_counter()
            masks = [r.mask for r in self.segmenter.segment(sv, q)]
            t1 = time.perf_counter()

            def one(vm):
                v, m = vm
                return self.candidates_of(v, m, auto_band(v.camera.width, v.camera.height) if self.band < 0
                                          else self.band)

            jobs = list(zip(views, masks))
            area = sum(int(np.count_nonzero(m)) for m in masks)
            # large masks on threads (their numpy and numba kernels release the GIL); a pool costs more than
            # small masks' lift
            got = thread_map(one, jobs) if area >= THREADED_LIFT_PIXELS else [one(j) for j in jobs]
            for (v, _), c in zip(jobs, got):
                cands[(q, v.index)] = c
                self.keep(q, v, c)
            secs["segment"] += t1 - t0
            secs["lift"] += time.perf_counter() - t1
