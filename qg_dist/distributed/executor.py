"""``RayExecutor``: the query run's executor on a Ray cluster (tile actors, compositor and reducer tasks).

Data flow for a batch of views (``render_views``)::

    driver: the store's index only (O(T)); per view, the tiles its index footprint reaches (numpy over tiles)
    tile actors: for each tile they own (tiles outside), render it for every view it reaches (views inside),
                 with the batch's channels (annotations label sets) blended in the same pass
                 -> one object per (view, tile) partial, in the object store
    compositor tasks: per view, fold that view's partials in kd front-to-back order (exact, = render_store),
                 threshold the channels into coverage masks, bit-packed (the small label windows of a
                 channel-only pass are folded in the driver: their partials are small, and a task of a new
                 job would wait ~1 s for a worker process to start)
    driver: rgb / max_id / max_weight (and masks) per view -> RenderedView

A spec of more channels than one pass carries goes through further channel-only passes on the actors;
``render_masks`` is such a pass for views already rendered (a warm query on cached views): the driver never
renders a tile itself, and a channel-only pass draws only the window of each view its instances can reach
(qg_dist.sources.label_window: the tiles outside it are never read). ``reduce`` runs one reducer task per
query (qg_dist/distributed/reducer.py) for batches of at least ``ray.reduce_min_queries`` queries, else in
the driver (a task of a new job waits for a worker to start, seconds a single warm query should not pay).

Scheduling: tiles go to actors in contiguous kd-order runs (neighbouring tiles share an actor); the driver
keeps at most ``max_in_flight`` render calls and compositor tasks pending (``ray.wait``), and views are
taken ``run.view_batch`` at a time, which bounds the partials alive in the object store to one batch.
Actors are spread over the nodes (``SPREAD``) and declare ``num_cpus``, ``memory``
(qg_dist/distributed/budget.py) and, only where the cluster has a GPU, a fractional ``num_gpus``; they
restart on a crash and render calls are retried (``max_restarts``, ``max_task_retries``): calls are pure,
so a retry gives the same partial and nothing is counted twice. Actors live from the first render to
``close`` (the whole query run), then report their loads, renders and peak private RSS.

Notes: driver memory is the index plus one batch of finished views; actor memory is bounded by its tile
budget (``cache_tiles`` tiles + one render + one batch of partials), whatever the scene size.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.config import Config
from qg_dist.distributed import budget
from qg_dist.distributed.faults import actor_env
from qg_dist.distributed.reducer import reduce_on_ray
from qg_dist.errors import QGInputError
from qg_dist.executors.base import query_candidates
from qg_dist.query.pipeline import reduce_query
from qg_dist.query.views import RenderedView
from qg_dist.render.channels import CHANNELS_PER_PASS, ChannelSpec
from qg_dist.sortlast.render import tiles_reaching
from qg_dist.sources.label_window import is_small, paste_masks, spec_window, tiles_in_window, window_camera
from qg_dist.store.order import camera_order

MIB = 1 << 20


def _ray():
    try:
        import ray
    except ImportError:  # pragma: no cover - the [ray] extra
        raise QGInputError(None, "--executor ray needs Ray: pip install 'qg-dist[ray]'") from None
    return ray


def assign_tiles(order: np.ndarray, n_actors: int) -> list[list[int]]:
    """Split tiles (given in a spatial order, e.g. kd leaf order) into ``n_actors`` contiguous runs of
    near-equal length."""
    order = [int(t) for t in order]
    n = max(1, min(int(n_actors), len(order)))
    cuts = np.linspace(0, len(order), n + 1).round().astype(int)
    return [order[cuts[i]:cuts[i + 1]] for i in range(n)]


class RayExecutor:
    """Tile actors over one store on a Ray cluster (connects, or starts a local one, when not initialised).

    ``source``: a StoreSource (anything else is a one-line error: Ray needs a store its workers can open).
    ``n_actors`` defaults to ``ray.actors``, else what the cluster's free CPUs hold beside one compositor."""

    name = "ray"

    def __init__(self, source, cfg: Config, *, address: str | None = None, n_actors: int | None = None,
                 storage_options: dict | None = None):
        self.url = source.tile_store_url()
        _ray()  # the [ray] extra, checked before any work
        self.source = source
        self.store = source.store  # the index only: tiles are read by the actors
        self.cfg = cfg
        self.ray_cfg = cfg.ray
        self.address = address
        self.backend = cfg.render.backend
        self.view_batch = cfg.run.view_batch
        self.n_actors = n_actors or cfg.ray.actors or None
        self.storage_options = storage_options
        self._actors = None
        self.assignment: list[list[int]] = []
        self.owner = np.zeros(self.store.n_tiles, np.int64)
        self.max_in_flight = 0
        self.stats: dict = {}
        self.final_info: list[dict] = []
        self.declared_memory = 0
        self.reducer_peak: dict = {}
        self.mask_pixels = self.mask_frame_pixels = 0  # pixels channels-only passes drew / would have drawn

    def _connect(self):
        """Ray, initialised on first use (a warm job whose views are all cached and reduced in the driver
        never starts or joins a cluster)."""
        ray = _ray()
        if not ray.is_initialized():
            ray.init(address=self.address, log_to_driver=False)
        return ray

    def _plan(self, ray) -> None:
        """Tiles to actors: contiguous runs of the kd leaf order, as many runs as actors."""
        n = self.n_actors
        if n is None:  # CPUs free now (not the cluster total): actors hold theirs for life, and compositor
            # tasks must still find one, or every view would wait forever
            cpus = float(ray.available_resources().get("CPU", 1.0))
            n = max(1, math.floor((cpus - self.ray_cfg.compositor_cpus) / self.ray_cfg.num_cpus))
        tile_of_node = np.asarray(self.store.tree.tile)
        leaf_order = tile_of_node[tile_of_node >= 0]  # leaves in node order: spatial neighbours together
        self.assignment = assign_tiles(leaf_order, n)
        for a, tiles in enumerate(self.assignment):
            self.owner[tiles] = a
        self.max_in_flight = int(self.ray_cfg.max_in_flight or 2 * len(self.assignment))
        self.has_gpu = float(ray.cluster_resources().get("GPU", 0.0)) > 0

    # -- actors ------------------------------------------------------------------------------------------

    def _actor_options(self, pixels_per_batch: int, channels: int = 0) -> dict:
        idx, rc = self.store.index, self.ray_cfg
        opts = dict(num_cpus=rc.num_cpus, scheduling_strategy="SPREAD", max_restarts=rc.max_restarts,
                    max_task_retries=rc.max_task_retries,
                    memory=budget.actor_memory(rc, int(idx.count.max()), int(idx.ghost_count.max()),
                                               pixels_per_batch, channels))
        if self.has_gpu and rc.num_gpus > 0:
            opts["num_gpus"] = rc.num_gpus
        env = actor_env()
        if env:
            opts["runtime_env"] = {"env_vars": env}
        return opts

    def actors(self, pixels_per_batch: int = 0, channels: int = 0) -> list:
        """The tile actors, started on first use with the memory a batch of ``pixels_per_batch`` pixels
        (and ``channels`` channels) needs."""
        if self._actors is None:
            ray = self._connect()
            self._plan(ray)
            from qg_dist.distributed.actors import TileWorker

            opts = self._actor_options(pixels_per_batch, channels)
            self.declared_memory = opts["memory"]
            cls = ray.remote(TileWorker).options(**opts)
            device = "cuda" if self.has_gpu and self.backend == "torch" else None
            self._actors = [cls.remote(self.url, tiles, cache_tiles=self.ray_cfg.cache_tiles, backend=self.backend,
                                       device=device, storage_options=self.storage_options)
                            for tiles in self.assignment]
        return self._actors

    def close(self) -> None:
        """Free the actors; their last ``info()`` (tiles, loads, renders, peak RSS) and the memory each
        declared stay in ``self.final_info`` / ``self.declared_memory``."""
        if self._actors is not None:
            ray = _ray()
            try:
                self.final_info = ray.get([a.info.remote() for a in self._actors], timeout=30)
            except Exception:  # an actor that cannot answer any more is still killed below
                self.final_info = []
            for a in self._actors:
                ray.kill(a)
            self._actors = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def actor_info(self) -> list[dict]:
        ray = _ray()
        return ray.get([a.info.remote() for a in self.actors()])

    def report(self) -> dict:
        """The actors' loads, renders and peak memory (asked of them while they live, else their last
        answer), the memory they declared, the reducers' peak."""
        if self._actors is not None:
            try:
                self.final_info = self.actor_info()
            except Exception:  # a dead actor: report what it said last
                pass
        out: dict = {"executor": self.name, "actors": [
            {"node": i["node"], "tiles": len(i["tiles"]), "loads": i["loads"], "renders": i["renders"],
             "load_s": round(i["load_s"], 2), "render_s": round(i["render_s"], 2),
             "peak_private_mib": round(i["peak_private_bytes"] / MIB, 1),  # what the budget bounds
             "peak_rss_mib": round(i["peak_rss_bytes"] / MIB, 1)}  # + object-store pages it touched
            for i in self.final_info]}
        if self.mask_frame_pixels:
            out.update(mask_pixels_drawn=self.mask_pixels, mask_pixels_of_frames=self.mask_frame_pixels)
        if self.declared_memory:
            out["actor_memory_declared_mib"] = round(self.declared_memory / MIB, 1)
        if self.reducer_peak:
            out["reducer_peak_private_mib"] = round(max(self.reducer_peak.values()) / MIB, 1)
            out["reducer_memory_declared_mib"] = round(budget.reducer_memory(self.ray_cfg) / MIB, 1)
        return out

    # -- rendering ---------------------------------------------------------------------------------------

    def render_views(self, cams: list[Camera], indices: list[int], *,
                     channels: ChannelSpec | None = None) -> list[RenderedView]:
        """RenderedView of ``cams[i]`` for each i in ``indices`` (in that order): image + max-weight map,
        equal to ``render_store`` per camera; with ``channels`` also their coverage masks."""
        indices = [int(i) for i in indices]
        chunks = [] if channels is None else channels.chunks(CHANNELS_PER_PASS)
        self.stats = {}  # views, tile_calls, partials, tiles_skipped (summed over batches) of this call
        out: list[RenderedView] = []
        for s in range(0, len(indices), self.view_batch):
            batch = indices[s:s + self.view_batch]
            first = self._render_batch(cams, batch, chunks[0] if chunks else None, image=True)
            rest = [self._window_batch(cams, batch, c) for c in chunks[1:]]
            for k, i in enumerate(batch):
                (rgb, max_id, max_weight), masks, drawn = first[k]
                if masks is not None and rest:
                    masks = np.concatenate([masks] + [r[k] for r in rest])
                out.append(RenderedView(i, cams[i], rgb, max_id, max_weight, masks, drawn=drawn))
        return out

    def render_masks(self, cams: list[Camera], indices: list[int], channels: ChannelSpec, *,
                     drawn: list | None = None) -> list[np.ndarray]:
        """Only the coverage masks of ``channels`` (channel-only passes on the actors), each chunk drawn in
        the window of each view its instances can reach (qg_dist.sources.label_window), a view they cannot
        reach costing nothing. ``drawn``: per view, where its tiles drew (``RenderedView.drawn``, or None):
        then only the tiles that drew inside the window are read, else those whose index footprint meets it."""
        indices = [int(i) for i in indices]
        drawn_of = dict(zip(indices, drawn)) if drawn is not None else {}
        out: list[np.ndarray] = []
        for s in range(0, len(indices), self.view_batch):
            batch = indices[s:s + self.view_batch]
            parts = [self._window_batch(cams, batch, c, drawn_of) for c in channels.chunks(CHANNELS_PER_PASS)]
            out += [np.concatenate([p[k] for p in parts]) for k in range(len(batch))]
        return out

    def _window_batch(self, cams: list[Camera], batch: list[int], spec: ChannelSpec,
                      drawn_of: dict | None = None) -> list[np.ndarray]:
        """[spec.n, H, W] masks per view of ``batch``, rendered through each view's window."""
        drawn_of = drawn_of or {}
        rects = [spec_window(self.source, spec, cams[i]) for i in batch]
        shown = [k for k, r in enumerate(rects) if r is not None]  # the views the instances can reach
        wins = [window_camera(cams[batch[k]], rects[k]) for k in shown]
        only = [tiles_in_window(drawn_of.get(batch[k]), rects[k]) for k in shown]
        got = []
        if wins:
            self.actors(sum(cams[i].width * cams[i].height for i in batch), CHANNELS_PER_PASS)  # full-view budget
            got = self._render_batch(wins, list(range(len(wins))), spec, image=False, only=only,
                                     cull=all(is_small(cams[batch[k]], rects[k]) for k in shown))
        self.mask_frame_pixels += sum(cams[i].width * cams[i].height for i in batch)
        self.mask_pixels += sum(c.width * c.height for c in wins)
        masks = dict(zip(shown, (m for _, m, _ in got)))
        return [paste_masks(masks.get(k), rects[k], cams[i], spec.n) for k, i in enumerate(batch)]

    def _reach(self, batch: list[Camera], only: list | None = None) -> dict[int, list[int]]:
        """Per tile, the views of ``batch`` its index footprint reaches (tiles no view reaches are never read);
        ``only[v]``: when not None, view v's tiles are at most those."""
        reach: dict[int, list[int]] = defaultdict(list)
        for v, cam in enumerate(batch):
            hit = tiles_reaching(self.store.index, self.store.clip_boxes, cam, None if only is None else only[v])
            for t in np.flatnonzero(hit):
                reach[int(t)].append(v)
        return reach

    def _render_batch(self, cams: list[Camera], indices: list[int], spec: ChannelSpec | None, *, image: bool,
                      only: list | None = None, cull: bool = False):
        """Per view of the batch: ((rgb, max_id, max_weight) or None, masks [S, H, W] bool or None, where
        each tile drew (DrawnBlocks)); ``only``: per view, the tiles it may read (None: any); ``cull``: the
        cameras are small windows (the actors cut each tile to them, qg_dist.sortlast.cull)."""
        from qg_dist.distributed.actors import composite_view

        ray = _ray()
        batch = [cams[i] for i in indices]
        nch = 0 if spec is None else spec.n
        actors = self.actors(sum(c.width * c.height for c in batch), CHANNELS_PER_PASS if spec is not None else 0)
        reach = self._reach(batch, only)
        cams_ref = {}  # one object per distinct set of views: cameras are sent once, by reference
        spec_ref = None if spec is None else ray.put(spec)
        part: dict[tuple[int, int], object] = {}  # (view, tile) -> ObjectRef of TilePartial | None
        pending: list = []
        n_calls = 0
        for t in sorted(reach):  # tiles outside ...
            views = reach[t]
            key = tuple(views)
            if key not in cams_ref:
                cams_ref[key] = ray.put([batch[v] for v in views])
            a = actors[int(self.owner[t])]
            refs = a.render.options(num_returns=len(views)).remote(t, cams_ref[key], spec_ref, cull)  # views inside
            refs = [refs] if len(views) == 1 else list(refs)
            for v, r in zip(views, refs):
                part[(v, t)] = r
            pending.append(refs[0])
            n_calls += 1
            if len(pending) >= self.max_in_flight:
                _, pending = ray.wait(pending, num_returns=len(pending) - self.max_in_flight + 1)
        comp = ray.remote(composite_view).options(
            num_cpus=self.ray_cfg.compositor_cpus,
            memory=budget.compositor_memory(max(c.width * c.height for c in batch), nch), max_retries=3)
        results: dict[int, object] = {}
        pending_c: dict = {}
        here = cull and not image  # small label windows: folded here, no compositor task waits for a worker
        for v, cam in enumerate(batch):
            order = [int(t) for t in camera_order(self.store.tree, cam) if (v, int(t)) in part]
            if here:
                results[v] = composite_view(cam.height, cam.width, [part[(v, t)] for t in order], nch, image)
                continue
            r = comp.remote(cam.height, cam.width, [part[(v, t)] for t in order], nch, image)  # refs nested
            pending_c[r] = v
            if len(pending_c) >= self.max_in_flight:
                done, _ = ray.wait(list(pending_c), num_returns=1)
                for d in done:
                    results[pending_c.pop(d)] = ray.get(d)
        for d, v in pending_c.items():
            results[v] = ray.get(d)
        for k, n in (("views", len(batch)), ("tile_calls", n_calls), ("partials", len(part)),
                     ("tiles_skipped", self.store.n_tiles - len(reach))):
            self.stats[k] = self.stats.get(k, 0) + n
        out = []
        for v, cam in enumerate(batch):
            img, packed, drawn = results[v]
            masks = None
            if packed is not None:
                masks = np.unpackbits(packed, count=nch * cam.height * cam.width).reshape(
                    nch, cam.height, cam.width).astype(bool)
            out.append((img, masks, drawn))
        return out

    # -- reducing ----------------------------------------------------------------------------------------

    def reduce(self, texts, cands, totals, cfg, *, multi=False, timings=None):
        if len(texts) >= self.ray_cfg.reduce_min_queries:
            self._connect()
            yield from reduce_on_ray(self.url, texts, cands, totals, cfg, self.ray_cfg, multi=multi,
                                     timings=timings, storage_options=self.storage_options,
                                     peak_rss=self.reducer_peak)
            return
        views = sorted(totals)
        for text in texts:
            yield text, reduce_query(self.source.positions, text, query_candidates(text, cands, views), cfg,
                                     multi=multi, timings=timings)
