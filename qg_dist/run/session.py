"""A query session: one scene source, its query views rendered once, any number of queries.

    with QuerySession(source, cams, cfg, segmenter, run_cache=cache, seg_key=key) as s:
        results, rows = s.run_batch(["red car", "tree"], "out/")      # qg query / qg batch

The session composes four parts that each do one job:

1. views (qg_dist/run/views.py): rendered by the executor (qg_dist/executors: local, or Ray tile actors
   for a store), ``run.view_batch`` views at a time, persisted in the run cache as they are made;
2. segment and lift (qg_dist/run/lift.py): every (query, view) pair's candidates, persisted likewise. A
   ``ChannelSegmenter`` (annotations) has its channels carried by the same render pass; views loaded from
   the cache get a channels-only pass, through the executor too;
3. reduce: the executor's reducer (in the driver, or one Ray task per query for a large batch);
4. outputs (qg_dist/run/outputs.py): instances.parquet, one PLY per instance, a preview per query, run.json.

A job killed half-way resumes from what the run cache holds; a later job on the same scene and cameras
starts warm. The executor lives as long as the session (Ray actors start on the first render): use the
session as a context manager, or call ``close``.

A resident session (``resident=True``, what qg serve holds; qg_dist/run/resident.py) keeps every view in
memory and its candidates too; ``warm`` renders every query view up front, with the label channels of a
segmenter's whole vocabulary. ``masks_query`` reduces masks made elsewhere (qg select: SAM prompted view
by view) exactly as a text query's, and ``write_results`` writes any results as run_batch does.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from qg_dist.cameras.model import Camera
from qg_dist.config import Config
from qg_dist.errors import QGInputError
from qg_dist.executors import executor_class
from qg_dist.query.candidates import ViewTotals
from qg_dist.query.lift import auto_band
from qg_dist.query.pipeline import QueryResult
from qg_dist.query.views import RenderedView, query_view_indices
from qg_dist.render.channels import CHANNELS_PER_PASS
from qg_dist.run.cache import RunCache
from qg_dist.run.fastlift import candidates_of_mask
from qg_dist.run.lift import Lifter
from qg_dist.run.outputs import result_rows, write_query_outputs, write_run_json, write_table
from qg_dist.run.resident import ResidentLifter
from qg_dist.run.views import ViewStore
from qg_dist.segment.base import channels_of, vocabulary_of

NO_SEGMENTER = ("no text segmenter (--segmenter none): this session answers clicks only (qg select, "
                "POST /api/select)")


class QuerySession:
    def __init__(self, source, cams: list[Camera], cfg: Config, segmenter, *, run_cache: RunCache | None = None,
                 seg_key: str = "", address: str | None = None, executor=None, resident: bool = False):
        self.source = source
        self.cams = cams
        self.cfg = cfg
        self.segmenter = segmenter
        self.run_cache = run_cache
        self.address = address
        self.resident = resident
        # the lifter makes each view's winner depth from the centres (ViewTotals.depth, ~25 ms a 960x540 view)
        # whatever query.occlusion_votes says: sessions of either setting share a run cache
        if resident:  # every view stays; candidates in memory, made in O(mask)
            self.views = ViewStore(cams, run_cache, keep_bytes=1 << 62)
            self.lifter = ResidentLifter(segmenter, run_cache, seg_key, band=cfg.query.boundary_band,
                                         positions=source.positions)
        else:
            self.views = ViewStore(cams, run_cache)
            self.lifter = Lifter(segmenter, run_cache, seg_key, band=cfg.query.boundary_band,
                                 positions=source.positions)
        self.render_seconds = 0.0
        self._executor = executor

    # -- lifecycle ---------------------------------------------------------------------------------------

    @property
    def executor(self):
        """The ``run.executor`` executor, made on first use and kept until ``close``."""
        if self._executor is None:
            self._executor = executor_class(self.cfg.run.executor)(self.source, self.cfg, address=self.address)
        return self._executor

    def close(self) -> None:
        if self._executor is not None:
            self._executor.close()

    def __enter__(self) -> "QuerySession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def view_indices(self) -> list[int]:
        idx = query_view_indices(len(self.cams), holdout_every=self.cfg.query.holdout_every,
                                 limit=self.cfg.query.views)
        if not idx:
            raise QGInputError(None, f"no query views: {len(self.cams)} camera(s), all held out "
                                     f"(every {self.cfg.query.holdout_every}th)")
        return idx

    def view(self, index: int) -> RenderedView:
        """The RenderedView of camera ``index``: from memory, the run cache, or rendered now."""
        return self.views.get(index, self.executor)

    # -- candidates --------------------------------------------------------------------------------------

    def _batch_views(self, batch: list[int], spec) -> dict[int, RenderedView]:
        """The views of ``batch``: cached ones as they are, the rest rendered (carrying ``spec``)."""
        views = {i: v for i in batch if (v := self.views.cached(i)) is not None}
        need = [i for i in batch if i not in views]
        if need:
            t0 = time.perf_counter()
            for v in self.executor.render_views(self.cams, need, channels=spec):
                if v.channel_masks is not None:
                    self.segmenter.accept(v.name, spec, v.channel_masks)
                    v.channel_masks = None
                self.views.add(v)
                views[v.index] = v
            self.render_seconds += time.perf_counter() - t0
        return views

    def _fill_channels(self, views: list[RenderedView], spec) -> None:
        """Channels-only passes for the views that still miss some of ``spec`` (loaded from the cache)."""
        by_spec: dict = {}
        for v in views:
            miss = self.segmenter.missing(v.name, spec)
            if miss is not None:
                by_spec.setdefault(miss, []).append(v)
        for miss, vs in by_spec.items():
            got = self.executor.render_masks(self.cams, [v.index for v in vs], miss,
                                             drawn=[v.drawn for v in vs])
            for v, masks in zip(vs, got):
                self.segmenter.accept(v.name, miss, masks)

    def warm(self, texts: list[str] | None = None, *, progress: bool = True, on_view=None) -> None:
        """Render (or load) every query view now, carrying the channels ``texts`` need (default: every text
        the segmenter's ``vocabulary`` names, when it has one), so that later queries render nothing (a
        resident session keeps them all). ``on_view(done, total)`` is called after each view batch."""
        if texts is None:
            texts = vocabulary_of(self.segmenter) if self.segmenter is not None else []
        spec = channels_of(self.segmenter, texts) if texts and self.segmenter is not None else None
        # one pass's worth of channels at a time over every view: a source that builds the channels' rows
        # per spec (MemorySource: [N, S] for the whole scene) builds each chunk's once, not once per view
        chunks = [None] if spec is None else spec.chunks(CHANNELS_PER_PASS)
        idx = self.view_indices()
        step = self.cfg.run.view_batch
        total = len(idx) * len(chunks)
        with tqdm(total=total, desc="views", unit="view", disable=not progress) as bar:
            for k, chunk in enumerate(chunks):
                for s in range(0, len(idx), step):
                    batch = idx[s:s + step]
                    views = self._batch_views(batch, chunk if k == 0 else None)
                    if chunk is not None:
                        self._fill_channels([views[i] for i in batch], chunk)
                    bar.update(len(batch))
                    if on_view is not None:
                        on_view(k * len(idx) + min(s + step, len(idx)), total)

    def candidates(self, texts: list[str], progress: bool = True) -> tuple[dict, dict]:
        """(ViewCandidates per (query, view index), seconds per stage) for every query view: loaded from
        the run cache where a previous run made them, else rendered, segmented, lifted and persisted view
        batch by view batch."""
        if self.segmenter is None:
            raise QGInputError(None, NO_SEGMENTER)
        idx = self.view_indices()
        cands: dict = {}
        secs = {"segment": 0.0, "lift": 0.0}
        todo = self.lifter.load(texts, self.cams, idx, cands)
        spec = channels_of(self.segmenter, texts) if todo else None
        step = self.cfg.run.view_batch
        with tqdm(total=len(idx), initial=len(idx) - len(todo), desc="views", unit="view",
                  disable=not progress or not todo) as bar:
            for s in range(0, len(todo), step):
                batch = todo[s:s + step]
                views = self._batch_views(batch, spec)
                if spec is not None:
                    t0 = time.perf_counter()
                    self._fill_channels([views[i] for i in batch], spec)
                    secs["segment"] += time.perf_counter() - t0
                self.lifter.lift(texts, [views[i] for i in batch], cands, secs)
                bar.update(len(batch))
        return cands, secs

    # -- queries -----------------------------------------------------------------------------------------

    def query(self, text: str, *, multi: bool = False) -> QueryResult:
        """One query, no files written."""
        cands, secs = self.candidates([text], progress=False)
        return next(self.executor.reduce([text], cands, self._totals(), self.cfg.query, multi=multi, timings=secs))[1]

    def _totals(self) -> dict:
        """Every query view's totals, with their winner depth (made now for totals a cache entry of an
        earlier version kept without it: the view is read, nothing is segmented again)."""
        out = {}
        for i in self.view_indices():
            t = self.lifter.totals[i]
            out[i] = t if t.depth is not None else self.lifter.with_depth(self.view(i))
        return out

    def view_totals(self, v: RenderedView) -> ViewTotals:
        """What view ``v`` shows whatever the query (made once per view, kept)."""
        if v.index not in self.lifter.totals:
            self.lifter.totals[v.index] = ViewTotals.of_view(v, self.lifter.positions)
        return self.lifter.with_depth(v)

    def masks_query(self, label: str, masks: dict, *, multi: bool = False,
                    timings: dict | None = None) -> QueryResult:
        """A query whose masks were made elsewhere (qg select): ``masks`` {camera index: [H, W] bool}; every
        query view without one counts as a view with an empty mask, and a view outside the query views
        (a held-out camera that was clicked) joins them. Lifted and reduced as a text query, through the
        executor's reducer."""
        idx = sorted(set(self.view_indices()) | set(masks))
        band = self.cfg.query.boundary_band
        cands, totals = {}, {}
        t0 = time.perf_counter()
        for i in idx:
            v = self.view(i)
            totals[i] = self.view_totals(v)
            m = masks.get(i)
            if m is None:
                m = np.zeros(v.max_id.shape, bool)
            b = auto_band(v.camera.width, v.camera.height) if band < 0 else band
            cands[(label, i)] = candidates_of_mask(v, m, totals[i], band=b)
        t = dict(timings or {})
        t["lift"] = t.get("lift", 0.0) + time.perf_counter() - t0
        return next(self.executor.reduce([label], cands, totals, self.cfg.query, multi=multi, timings=t))[1]

    def write_results(self, out_dir: str | Path, results: list[QueryResult], *, multi: bool = False,
                      extra: dict | None = None) -> list[dict]:
        """What run_batch writes, for results made otherwise (masks_query, a service's queries): per query its
        PLYs and preview, the table of all of them, run.json (with ``extra`` merged in). Returns the rows."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        rows = []
        for res in results:
            write_query_outputs(out, self.source, self.view, res)
            rows += result_rows(res, self.source.positions)
        write_table(out / "instances.parquet", rows)
        write_run_json(out / "run.json", {**self.info([r.query for r in results], multi), **(extra or {})})
        return rows

    def run_batch(self, queries: list[str], out_dir: str | Path, *, multi: bool = False,
                  progress: bool = True) -> tuple[list[QueryResult], list[dict]]:
        """Run every query on the shared renders; write the table and per-query files into out_dir."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        texts = list(dict.fromkeys(queries))  # a repeated query is computed once
        cands, secs = self.candidates(texts, progress)
        share = {k: v / max(len(texts), 1) for k, v in secs.items()}  # amortised over the batch
        rows_of, by_text = {}, {}
        with tqdm(total=len(texts), desc="queries", unit="query", disable=not progress or len(texts) < 2) as bar:
            for text, res in self.executor.reduce(texts, cands, self._totals(), self.cfg.query, multi=multi,
                                                  timings=share):
                write_query_outputs(out, self.source, self.view, res)
                # the renders are shared: each row reports the one render pass, amortised over the batch
                rows_of[text] = result_rows(res, self.source.positions, self.render_seconds / max(len(texts), 1))
                res.masks = []  # written into the preview; a batch of many queries does not keep them all
                by_text[text] = res
                bar.update()
        results = [by_text[t] for t in queries]
        rows = [r for t in queries for r in rows_of[t]]
        write_table(out / "instances.parquet", rows)
        write_run_json(out / "run.json", self.info(queries, multi))
        return results, rows

    def info(self, queries: list[str], multi: bool) -> dict:
        """What run.json records: the queries, the views, the config, what the cache and executor did."""
        info = {"queries": queries, "multi": multi, "n_gaussians": len(self.source),
                "query_views": [self.cams[i].name for i in self.view_indices()],
                "render_seconds": self.render_seconds, "config": dataclasses.asdict(self.cfg),
                "source": self.source.report()}
        if self.run_cache is not None:
            info["run_cache"] = self.run_cache.stats()
        if self._executor is not None:
            info["executor"] = self._executor.report()
        return info


def summary_lines(results: list[QueryResult]) -> list[str]:
    lines = []
    for r in results:
        if not r.instances:
            lines.append(f"{r.query!r}: no instance found (matched nothing in {len(r.view_indices)} views)")
            continue
        for inst in r.instances:
            lines.append(f"{r.query!r} #{inst.rank}: {len(inst.ids):,} Gaussians, score {inst.score:.3f}, "
                         f"views {r.views_used}")
    return lines
