"""A query session: one scene, its query views rendered once, any number of queries (qg query / qg batch)."""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from qg_dist.cameras.model import Camera
from qg_dist.config import Config
from qg_dist.errors import QGInputError
from qg_dist.query.outputs import result_rows, write_query_outputs, write_table
from qg_dist.query.pipeline import QueryResult, run_query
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


@dataclass
class QuerySession:
    scene: GaussianScene  # or a TileStore: rendered through its tiles, positions read tile by tile
    cameras: list[Camera]
    cfg: Config
    segmenter: object
    views: list[RenderedView] | None = None
    render_seconds: float = 0.0
    tile_cache: object = None  # qg_dist.tiles.cache.TileCache for a store (shared by renders and labels)
    executor: str = "local"  # local: in-process; ray: tile actors on a Ray cluster (stores only)
    address: str | None = None  # Ray address for executor "ray" (None/auto: local or the running cluster)
    _positions: object = None

    @property
    def positions(self):
        """The positions source: ArrayPositions of the scene, or StorePositions of the store."""
        if self._positions is None:
            from qg_dist.query.positions import ArrayPositions, StorePositions
            from qg_dist.store.reader import TileStore

            self._positions = (StorePositions(self.scene) if isinstance(self.scene, TileStore)
                               else ArrayPositions(self.scene.positions))
        return self._positions

    def render(self, progress: bool = True) -> list[RenderedView]:
        if self.views is None:
            idx = query_view_indices(len(self.cameras), holdout_every=self.cfg.query.holdout_every,
                                     limit=self.cfg.query.views)
            if not idx:
                raise QGInputError(None, f"no query views: {len(self.cameras)} camera(s), all held out "
                                         f"(every {self.cfg.query.holdout_every}th)")
            t0 = time.perf_counter()
            if self.executor == "ray":
                from qg_dist.dist.executor import RayExecutor
                from qg_dist.store.reader import TileStore

                if not isinstance(self.scene, TileStore):
                    raise QGInputError(None, "--executor ray needs a tile store (qg tile SCENE --out STORE.zarr)")
                with RayExecutor(self.scene.url, address=self.address, backend=self.cfg.render.backend) as ex:
                    self.views = ex.render_views(self.cameras, idx)
            else:
                self.views = render_views(self.scene, self.cameras, idx, backend=self.cfg.render.backend,
                                          progress=progress, cache=self.tile_cache)
            self.render_seconds = time.perf_counter() - t0
        return self.views

    def query(self, text: str, *, multi: bool = False) -> QueryResult:
        return run_query(self.positions, self.render(), text, self.segmenter, self.cfg.query, multi=multi)

    def run_batch(self, queries: list[str], out_dir: str | Path, *, multi: bool = False,
                  progress: bool = True) -> tuple[list[QueryResult], list[dict]]:
        """Run every query on the shared renders; write the table and per-query files into out_dir."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.render(progress)
        prepare = getattr(self.segmenter, "prepare", None)
        if prepare is not None:  # e.g. annotations: one label render per view for every query of the batch
            prepare([SegView(v.name, v.rgb, v.camera, v.index) for v in self.views], queries)
        results, rows = [], []
        for text in tqdm(queries, desc="queries", unit="query", disable=not progress or len(queries) < 2):
            res = self.query(text, multi=multi)
            write_query_outputs(out, self.scene, self.views, res, cache=self.tile_cache)
            # the renders are shared: each row reports the one render pass, amortised over the batch
            rows += result_rows(res, self.positions, self.render_seconds / max(len(queries), 1))
            results.append(res)
        write_table(out / "instances.parquet", rows)
        atomic_write_text(out / "run.json", json.dumps({
            "queries": queries, "multi": multi, "n_gaussians": len(self.positions), "query_views": [v.name for v in self.views],
            "render_seconds": self.render_seconds, "config": dataclasses.asdict(self.cfg)}, indent=1))
        return results, rows


def summary_lines(results: list[QueryResult]) -> list[str]:
    lines = []
    for r in results:
        if not r.instances:
            lines.append(f"{r.query!r}: no instance found (matched nothing in {len(r.masks)} views)")
            continue
        for inst in r.instances:
            lines.append(f"{r.query!r} #{inst.rank}: {len(inst.ids):,} Gaussians, score {inst.score:.3f}, "
                         f"views {r.views_used}")
    return lines


def default_beside(scene_path: str, name: str) -> str | None:
    p = Path(scene_path).parent / name
    return str(p) if p.is_file() else None

