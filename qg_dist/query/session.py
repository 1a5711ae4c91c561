"""A query session: one scene, its query views rendered once, any number of queries (qg query / qg batch)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from qg_dist.cameras.model import Camera
from qg_dist.config import Config
from qg_dist.errors import QGInputError
from qg_dist.query.outputs import result_rows, write_query_outputs, write_table
from qg_dist.query.checkpoint import RunCache, ViewCandidates, ViewTotals
from qg_dist.query.pipeline import QueryResult, reduce_query
from qg_dist.query.views import RenderedView, query_view_indices, render_views
from qg_dist.scene.model import GaussianScene
from qg_dist.segment.base import SegView
from qg_dist.util.atomic import atomic_write_text


def make_segmenter(cfg: Config, scene, *, labels_path=None, instances_path=None, masks_dir=None,
                   models_dir=None, tile_cache=None):
    """``scene``: a GaussianScene, or a TileStore (annotations then use the labels stored in its tiles)."""
    s = cfg.segment
    if s.segmenter == "annotations":
        from qg_dist.scene.labels import read_instances, read_labels
        from qg_dist.segment.annotations import AnnotationSegmenter, StoreAnnotationSegmenter
        from qg_dist.segment.degrade import Degradation
        from qg_dist.store.reader import TileStore

        if isinstance(scene, TileStore):
            if not instances_path:
                raise QGInputError(None, "--segmenter annotations needs --instances I.json")
            if labels_path:
                raise QGInputError(labels_path, "a store carries its labels (qg tile --labels): drop --labels")
            _, instances = read_instances(instances_path)
            deg = Degradation(s.mask_dilate, s.mask_erode, s.mask_drop, s.mask_blobs, s.mask_seed)
            return StoreAnnotationSegmenter(scene, instances, degradation=deg, backend=cfg.render.backend,
                                            cache=tile_cache)
        if not labels_path or not instances_path:
            raise QGInputError(None, "--segmenter annotations needs --labels L.npy and --instances I.json "
                                     "(or labels.npy and instances.json beside the scene)")
        labels = read_labels(labels_path, len(scene))
        _, instances = read_instances(instances_path)
        deg = Degradation(s.mask_dilate, s.mask_erode, s.mask_drop, s.mask_blobs, s.mask_seed)
        return AnnotationSegmenter(scene, labels, instances, degradation=deg, backend=cfg.render.backend)
    if s.segmenter == "masks":
        from qg_dist.segment.masks import MaskFolderSegmenter

        if not masks_dir:
            raise QGInputError(None, "--segmenter masks needs --masks DIR (one <img_name>.png per view)")
        return MaskFolderSegmenter(masks_dir)
    if s.segmenter == "grounded-sam":
        from qg_dist.segment.grounded_sam import GroundedSamSegmenter

        return GroundedSamSegmenter(models_dir, box_threshold=s.box_threshold, text_threshold=s.text_threshold,
                                    device=cfg.render.device)
    raise QGInputError(None, f"unknown segmenter {s.segmenter!r} (annotations, masks, grounded-sam)")


RAY_REDUCE_MIN_QUERIES = 4


@dataclass
class QuerySession:
    """Render the query views once, segment and lift them for every query, then reduce query by query.

    With a ``run_cache`` (qg_dist/query/checkpoint.py) every rendered view and every (query, view)
    candidate set is persisted as it is made: a job killed half-way resumes from what it left (only the
    missing views are rendered and segmented), and a later job on the same scene and cameras starts warm
    from the cached views. Views are taken ``view_batch`` at a time, so at most one batch of renders is in
    memory beside the sparse candidates (when a cache holds the renders; without one they stay in memory
    for the previews)."""

    scene: GaussianScene  # or a TileStore: rendered through its tiles, positions read tile by tile
    cameras: list[Camera]
    cfg: Config
    segmenter: object
    render_seconds: float = 0.0
    tile_cache: object = None  # qg_dist.tiles.cache.TileCache for a store (shared by renders and labels)
    executor: str = "local"  # local: in-process; ray: tile actors on a Ray cluster (stores only)
    address: str | None = None  # Ray address for executor "ray" (None/auto: local or the running cluster)
    run_cache: RunCache | None = None  # persisted views and candidates (resume, warm start); None: memory only
    seg_key: str = ""  # segmenter identity (checkpoint.segmenter_identity): part of every candidate's key
    view_batch: int = 8  # views rendered, segmented and persisted together
    _positions: object = None
    _prepared: object = None  # _render_scene()
    _views: dict = field(default_factory=dict)  # camera index -> RenderedView kept in memory
    _totals: dict = field(default_factory=dict)  # camera index -> ViewTotals
    ray_stats: dict = field(default_factory=dict)  # executor "ray": actors' and reducers' peak RSS (run.json)

    @property
    def positions(self):
        """The positions source: ArrayPositions of the scene, or StorePositions of the store."""
        if self._positions is None:
            from qg_dist.query.positions import ArrayPositions, StorePositions
            from qg_dist.store.reader import TileStore

            self._positions = (StorePositions(self.scene) if isinstance(self.scene, TileStore)
                               else ArrayPositions(self.scene.positions))
        return self._positions

    def _render_scene(self):
        """What the local renderer takes: a store as is, a scene with its cpu activations made once per job."""
        if self._prepared is None:
            from qg_dist.store.reader import TileStore

            self._prepared = self.scene
            if self.cfg.render.backend == "cpu" and not isinstance(self.scene, TileStore):
                from qg_dist.render.cpu import prepare

                self._prepared = prepare(self.scene)
        return self._prepared

    def view_indices(self) -> list[int]:
        idx = query_view_indices(len(self.cameras), holdout_every=self.cfg.query.holdout_every,
                                 limit=self.cfg.query.views)
        if not idx:
            raise QGInputError(None, f"no query views: {len(self.cameras)} camera(s), all held out "
                                     f"(every {self.cfg.query.holdout_every}th)")
        return idx

    # -- views -------------------------------------------------------------------------------------------

    @contextlib.contextmanager
    def _renderer(self, progress: bool):
        """A function rendering a list of camera indices, open for the whole job: Ray actors start on the
        first call (a job whose views are all cached starts none) and live across view batches."""
        if self.executor == "ray":
            from qg_dist.store.reader import TileStore

            if not isinstance(self.scene, TileStore):
                raise QGInputError(None, "--executor ray needs a tile store (qg tile SCENE --out STORE.zarr)")
        with contextlib.ExitStack() as stack:
            ex = []

            def render(idx: list[int], label_sets=None) -> list[RenderedView]:
                """label_sets: label channels of the annotations segmenter carried by the same pass."""
                if self.executor != "ray":
                    feats = None if label_sets is None else self.segmenter.render_features(label_sets)
                    return render_views(self._render_scene(), self.cameras, idx, backend=self.cfg.render.backend,
                                        progress=False, cache=self.tile_cache, features=feats)
                if not ex:
                    from qg_dist.dist.executor import RayExecutor

                    ex.append(stack.enter_context(RayExecutor(self.scene.url, address=self.address,
                                                              backend=self.cfg.render.backend,
                                                              view_batch=self.view_batch)))
                return ex[0].render_views(self.cameras, idx, label_sets=label_sets)

            yield render
        if ex:  # the actors are gone: keep what they reported (run.json)
            mib = 1 << 20
            self.ray_stats["actors"] = [
                {"node": i["node"], "tiles": len(i["tiles"]), "loads": i["loads"], "renders": i["renders"],
                 "load_s": round(i["load_s"], 2), "render_s": round(i["render_s"], 2),
                 "peak_private_mib": round(i["peak_private_bytes"] / mib, 1),  # what the budget bounds
                 "peak_rss_mib": round(i["peak_rss_bytes"] / mib, 1)}  # + object-store pages it touched
                for i in ex[0].final_info]
            self.ray_stats["actor_memory_declared_mib"] = round(ex[0].declared_memory / mib, 1)

    def view(self, index: int) -> RenderedView:
        """The RenderedView of camera ``index``: from memory, the run cache, or rendered now."""
        v = self._views.get(index)
        if v is None and self.run_cache is not None:
            v = self.run_cache.view(index, self.cameras[index])
        if v is None:
            with self._renderer(False) as render:
                v = render([index])[0]
            if self.run_cache is not None:
                self.run_cache.put_view(v)
        return v

    # -- candidates --------------------------------------------------------------------------------------

    def _cached_candidates(self, texts: list[str], idx: list[int], cands: dict) -> list[int]:
        """Load what the run cache holds into ``cands``; return the views still missing a query."""
        rc, todo = self.run_cache, []
        for i in idx:
            cam = self.cameras[i]
            if rc is None or not all(rc.has_candidates(self.seg_key, q, cam) for q in texts):
                todo.append(i)
                continue
            totals = self._totals.get(i) or rc.totals(cam)
            got = None if totals is None else [rc.candidates(self.seg_key, q, i, cam, totals) for q in texts]
            if got is None or any(g is None for g in got):
                todo.append(i)
                continue
            self._totals[i] = totals
            for q, g in zip(texts, got):
                cands[(q, i)] = g
        return todo

    def candidates(self, texts: list[str], progress: bool = True) -> tuple[dict, dict]:
        """(ViewCandidates per (query, view index), seconds per stage) for every query view: loaded from
        the run cache where a previous run made them, else rendered, segmented, lifted and persisted view
        batch by view batch."""
        idx = self.view_indices()
        cands: dict = {}
        secs = {"segment": 0.0, "lift": 0.0}
        todo = self._cached_candidates(texts, idx, cands)
        keep = self.run_cache is None  # without a cache the previews need the renders in memory
        bar = tqdm(total=len(idx), initial=len(idx) - len(todo), desc="views", unit="view",
                   disable=not progress or not todo)
        # annotations label channels ride along with the image render: one pass per view batch, not two
        fuse = getattr(self.segmenter, "label_sets", None)
        spec = fuse(texts) if fuse is not None else None
        with self._renderer(progress) as render:
            for s in range(0, len(todo), self.view_batch):
                batch = todo[s:s + self.view_batch]
                views, need = {}, []
                for i in batch:
                    v = self._views.get(i) or (self.run_cache.view(i, self.cameras[i]) if self.run_cache else None)
                    if v is None:
                        need.append(i)
                    else:
                        views[i] = v
                if need:
                    t0 = time.perf_counter()
                    for v in render(need, spec):
                        if v.feature is not None:
                            self.segmenter.accept(v.name, v.feature, v.alpha, spec)
                            v.feature = v.alpha = None
                        views[v.index] = v
                        if self.run_cache is not None:
                            self.run_cache.put_view(v)
                    self.render_seconds += time.perf_counter() - t0
                seg_views = [views[i] for i in batch]
                self._segment_batch(texts, seg_views, cands, secs)
                if keep:
                    self._views.update(views)
                bar.update(len(batch))
        bar.close()
        return cands, secs

    def _segment_batch(self, texts: list[str], views: list[RenderedView], cands: dict, secs: dict) -> None:
        sv = [SegView(v.name, v.rgb, v.camera, v.index) for v in views]
        t0 = time.perf_counter()
        prepare = getattr(self.segmenter, "prepare", None)
        if prepare is not None:  # e.g. annotations: one label render per view for every query of the batch
            prepare(sv, texts)
        secs["segment"] += time.perf_counter() - t0
        for v in views:
            if v.index not in self._totals:
                self._totals[v.index] = ViewTotals.of_view(v)
                if self.run_cache is not None:
                    self.run_cache.put_totals(v.camera, self._totals[v.index])
        for q in texts:
            t0 = time.perf_counter()
            masks = [r.mask for r in self.segmenter.segment(sv, q)]
            t1 = time.perf_counter()
            for v, m in zip(views, masks):
                c = ViewCandidates.of_view(v, m, self._totals[v.index])
                cands[(q, v.index)] = c
                if self.run_cache is not None:
                    self.run_cache.put_candidates(self.seg_key, q, v.camera, c)
            secs["segment"] += t1 - t0
            secs["lift"] += time.perf_counter() - t1

    def _reduce(self, texts: list[str], cands: dict, timings: dict, multi: bool):
        """(text, QueryResult) per query: reducer tasks on Ray for executor "ray" and a batch of at least
        ``RAY_REDUCE_MIN_QUERIES`` queries, else one by one here (a task of a new job waits for a Ray
        worker to start and import the package, seconds a single warm query should not pay)."""
        if self.executor == "ray" and len(texts) >= RAY_REDUCE_MIN_QUERIES:
            from qg_dist.dist.reducer import reduce_on_ray

            from qg_dist.dist.reducer import REDUCER_MEMORY

            rss: dict = {}
            yield from reduce_on_ray(self.scene.url, texts, cands, self._totals, self.cfg.query, multi=multi,
                                     timings=timings, address=self.address, peak_rss=rss)
            if rss:
                self.ray_stats["reducer_peak_private_mib"] = round(max(rss.values()) / (1 << 20), 1)
                self.ray_stats["reducer_memory_declared_mib"] = round(REDUCER_MEMORY / (1 << 20), 1)
            return
        idx = self.view_indices()
        for text in texts:
            yield text, reduce_query(self.positions, text, [cands[(text, i)] for i in idx], self.cfg.query,
                                     multi=multi, timings=timings)

    # -- queries -----------------------------------------------------------------------------------------

    def query(self, text: str, *, multi: bool = False) -> QueryResult:
        cands, secs = self.candidates([text], progress=False)
        return reduce_query(self.positions, text, [cands[(text, i)] for i in self.view_indices()],
                            self.cfg.query, multi=multi, timings=secs)

    def run_batch(self, queries: list[str], out_dir: str | Path, *, multi: bool = False,
                  progress: bool = True) -> tuple[list[QueryResult], list[dict]]:
        """Run every query on the shared renders; write the table and per-query files into out_dir."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        texts = list(dict.fromkeys(queries))  # a repeated query is computed once
        cands, secs = self.candidates(texts, progress)
        idx = self.view_indices()
        share = {k: v / max(len(texts), 1) for k, v in secs.items()}  # amortised over the batch
        rows_of, by_text = {}, {}
        bar = tqdm(total=len(texts), desc="queries", unit="query", disable=not progress or len(texts) < 2)
        for text, res in self._reduce(texts, cands, share, multi):
            write_query_outputs(out, self.scene, self.view, res, cache=self.tile_cache)
            # the renders are shared: each row reports the one render pass, amortised over the batch
            rows_of[text] = result_rows(res, self.positions, self.render_seconds / max(len(texts), 1))
            res.masks = []  # written into the preview; a batch of many queries does not keep them all
            by_text[text] = res
            bar.update()
        bar.close()
        results = [by_text[t] for t in queries]
        rows = [r for t in queries for r in rows_of[t]]
        write_table(out / "instances.parquet", rows)
        info = {"queries": queries, "multi": multi, "n_gaussians": len(self.positions),
                "query_views": [self.cameras[i].name for i in idx], "render_seconds": self.render_seconds,
                "config": dataclasses.asdict(self.cfg)}
        if self.run_cache is not None:
            info["run_cache"] = self.run_cache.stats()
        if self.ray_stats:
            info["ray"] = self.ray_stats
        atomic_write_text(out / "run.json", json.dumps(info, indent=1))
        return results, rows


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


def default_beside(scene_path: str, name: str) -> str | None:
    p = Path(scene_path).parent / name
    return str(p) if p.is_file() else None

