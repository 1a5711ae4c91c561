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
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from tqdm import tqdm

from qg_dist.cameras.model import Camera
from qg_dist.config import Config
from qg_dist.errors import QGInputError
from qg_dist.executors import executor_class
from qg_dist.query.pipeline import QueryResult
from qg_dist.query.views import RenderedView, query_view_indices
from qg_dist.run.cache import RunCache
from qg_dist.run.lift import Lifter
from qg_dist.run.outputs import result_rows, write_query_outputs, write_run_json, write_table
from qg_dist.run.views import ViewStore
from qg_dist.segment.base import channels_of


class QuerySession:
    def __init__(self, source, cams: list[Camera], cfg: Config, segmenter, *, run_cache: RunCache | None = None,
                 seg_key: str = "", address: str | None = None, executor=None):
        self.source = source
        self.cams = cams
        self.cfg = cfg
        self.segmenter = segmenter
        self.run_cache = run_cache
        self.address = address
        self.views = ViewStore(cams, run_cache)
        self.lifter = Lifter(segmenter, run_cache, seg_key)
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
            for v, masks in zip(vs, self.executor.render_masks(self.cams, [v.index for v in vs], miss)):
                self.segmenter.accept(v.name, miss, masks)

    def candidates(self, texts: list[str], progress: bool = True) -> tuple[dict, dict]:
        """(ViewCandidates per (query, view index), seconds per stage) for every query view: loaded from
        the run cache where a previous run made them, else rendered, segmented, lifted and persisted view
        batch by view batch."""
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
        return {i: self.lifter.totals[i] for i in self.view_indices()}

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
