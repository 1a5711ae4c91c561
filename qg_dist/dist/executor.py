"""``RayExecutor``: the tile-parallel render of query views on a Ray cluster, and id -> position lookups.

Data flow for a batch of views (``render_views``)::

    driver: the store's index only (O(T)); per tile, the views its index footprint reaches
    tile actors: for each tile they own (tiles outside), render it for every view it reaches (views inside)
                 -> one object per (view, tile) partial, in the object store
    compositor tasks: per view, fold that view's partials in kd front-to-back order (exact, = render_store)
    driver: rgb / max_id / max_weight per view -> RenderedView

Scheduling: tiles go to actors in contiguous kd-order runs (neighbouring tiles share an actor); the driver
keeps at most ``max_in_flight`` render calls and compositor tasks pending (``ray.wait``), and views are
taken ``view_batch`` at a time, which bounds the partials alive in the object store to one batch.
Actors are spread over the nodes (``SPREAD``) and declare ``num_cpus``, ``memory`` (``ActorBudget.actor_memory``) and, only where the cluster has a
GPU, a fractional ``num_gpus``; they restart on a crash and render calls are retried (``max_restarts``,
``max_task_retries``): calls are pure, so a retry gives the same partial and nothing is counted twice.

Notes: driver memory is the index plus one batch of finished views; actor memory is bounded by its tile
budget (``cache_tiles`` tiles + one render + one batch of partials), whatever the scene size.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.dist.budget import ActorBudget
from qg_dist.query.views import RenderedView


def _ray():
    try:
        import ray
    except ImportError:  # pragma: no cover - the [ray] extra
        from qg_dist.errors import QGInputError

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

    ``n_actors`` defaults to what the cluster's free CPUs hold beside one compositor task. Use as a context
    manager, or call ``close()``, to free the actors."""

    def __init__(self, store_url: str, *, address: str | None = None, n_actors: int | None = None,
                 budget: ActorBudget | None = None, backend: str = "cpu", view_batch: int = 8,
                 max_in_flight: int | None = None, storage_options: dict | None = None,
                 _crash_marker: str | None = None):
        from qg_dist.store.reader import open_store

        ray = _ray()
        if not ray.is_initialized():
            ray.init(address=address, log_to_driver=False)
        self.store_url = str(store_url)
        self.store = open_store(self.store_url, storage_options=storage_options)  # index only
        self.budget = budget or ActorBudget()
        self.backend = backend
        self.view_batch = max(1, int(view_batch))
        self.has_gpu = float(ray.cluster_resources().get("GPU", 0.0)) > 0
        # CPUs free now (not the cluster total): actors hold theirs for life, and compositor tasks must
        # still find one, or every view would wait forever
        cpus = float(ray.available_resources().get("CPU", 1.0))
        if n_actors is None:
            n_actors = max(1, math.floor((cpus - self.budget.compositor_cpus) / self.budget.num_cpus))
        tile_of_node = np.asarray(self.store.tree.tile)
        leaf_order = tile_of_node[tile_of_node >= 0]  # leaves in node order: spatial neighbours together
        self.assignment = assign_tiles(leaf_order, n_actors)
        self.owner = np.empty(self.store.n_tiles, np.int64)
        for a, tiles in enumerate(self.assignment):
            self.owner[tiles] = a
        self.max_in_flight = int(max_in_flight or 2 * len(self.assignment))
        self.storage_options = storage_options
        self._crash_marker = _crash_marker
        self._actors = None
        self.stats: dict = {}
        self.final_info: list[dict] = []
        self.declared_memory = 0

    # -- actors ------------------------------------------------------------------------------------------

    def _actor_options(self, pixels_per_batch: int, channels: int = 0) -> dict:
        idx = self.store.index
        b = self.budget
        opts = dict(num_cpus=b.num_cpus, scheduling_strategy="SPREAD", max_restarts=b.max_restarts, max_task_retries=b.max_task_retries,
                    memory=b.actor_memory(int(idx.count.max()), int(idx.ghost_count.max()), pixels_per_batch,
                                          channels))
        if self.has_gpu and b.num_gpus > 0:
            opts["num_gpus"] = b.num_gpus
        return opts

    def actors(self, pixels_per_batch: int = 0, channels: int = 0) -> list:
        """The tile actors, started on first use with the memory a batch of ``pixels_per_batch`` pixels
        (and ``channels`` label channels) needs."""
        if self._actors is None:
            ray = _ray()
            from qg_dist.dist.actors import TileWorker

            opts = self._actor_options(pixels_per_batch, channels)
            self.declared_memory = opts["memory"]
            cls = ray.remote(TileWorker).options(**opts)
            device = "cuda" if self.has_gpu and self.backend == "torch" else None
            self._actors = [cls.remote(self.store_url, tiles, cache_tiles=self.budget.cache_tiles,
                                       backend=self.backend, device=device, storage_options=self.storage_options,
                                       crash_marker=self._crash_marker if a == 0 else None)
                            for a, tiles in enumerate(self.assignment)]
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

    # -- rendering ---------------------------------------------------------------------------------------

    def render_views(self, cams: list[Camera], indices: list[int], *, progress: bool = False,
                     label_sets=None) -> list[RenderedView]:
        """RenderedView of ``cams[i]`` for each i in ``indices`` (in that order): image + max-weight map,
        equal to ``render_store`` per camera; with ``label_sets`` (LabelSets) also its label channels."""
        indices = [int(i) for i in indices]
        self.stats = {}  # views, tile_calls, partials, tiles_skipped (summed over batches) of this call
        out: list[RenderedView] = []
        for s in range(0, len(indices), self.view_batch):
            out += self._render_batch(cams, indices[s:s + self.view_batch], label_sets)
            if progress:
                print(f"rendered {len(out)}/{len(indices)} views", flush=True)
        return out

    def _render_batch(self, cams: list[Camera], indices: list[int], label_sets=None) -> list[RenderedView]:
        from qg_dist.dist.actors import composite_view
        from qg_dist.store.order import camera_order
        from qg_dist.tiles.tile_render import tile_index_footprint

        ray = _ray()
        batch = [cams[i] for i in indices]
        nch = 0 if label_sets is None else len(label_sets.sets)
        actors = self.actors(sum(c.width * c.height for c in batch), nch)
        tree, index = self.store.tree, self.store.index
        # which views each tile reaches, from the index alone (tiles no view reaches are never loaded)
        reach: dict[int, list[int]] = defaultdict(list)
        for v, cam in enumerate(batch):
            for t in range(self.store.n_tiles):
                if tile_index_footprint(tree, index, t, cam) is not None:
                    reach[t].append(v)
        cams_ref = {}  # one object per distinct set of views: cameras are sent once, by reference
        part: dict[tuple[int, int], object] = {}  # (view, tile) -> ObjectRef of TilePartial | None
        pending: list = []
        n_calls = 0
        for t in sorted(reach):  # tiles outside ...
            views = reach[t]
            key = tuple(views)
            if key not in cams_ref:
                cams_ref[key] = ray.put([batch[v] for v in views])
            a = actors[int(self.owner[t])]
            refs = a.render.options(num_returns=len(views)).remote(t, cams_ref[key], label_sets)  # ... views inside
            refs = [refs] if len(views) == 1 else list(refs)
            for v, r in zip(views, refs):
                part[(v, t)] = r
            pending.append(refs[0])
            n_calls += 1
            if len(pending) >= self.max_in_flight:
                _, pending = ray.wait(pending, num_returns=len(pending) - self.max_in_flight + 1)
        comp = ray.remote(composite_view).options(
            num_cpus=self.budget.compositor_cpus,
            memory=self.budget.compositor_memory(max(c.width * c.height for c in batch), nch),
            max_retries=3)
        results: dict[int, object] = {}
        pending_c: dict = {}
        for v, cam in enumerate(batch):
            order = [int(t) for t in camera_order(tree, cam) if (v, int(t)) in part]
            r = comp.remote(cam.height, cam.width, [part[(v, t)] for t in order])  # refs nested: fetched lazily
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
        for v, i in enumerate(indices):
            rgb, max_id, max_weight, feature, alpha = results[v]
            out.append(RenderedView(i, cams[i], rgb, max_id, max_weight, feature, alpha))
        return out

    # -- id lookups --------------------------------------------------------------------------------------

    def resolve_positions(self, ids: np.ndarray) -> np.ndarray:
        """Centres [n, 3] float32 of Gaussian ids [n] (input vertex order), asked of the actors owning them."""
        ray = _ray()
        ids = np.asarray(ids, np.int64).reshape(-1)
        out = np.empty((len(ids), 3), np.float32)
        if len(ids) == 0:
            return out
        tiles, _ = self.store.locate(ids)
        by_actor = self.owner[tiles]
        actors = self.actors()
        sel = {int(a): np.flatnonzero(by_actor == a) for a in np.unique(by_actor)}
        refs = {a: actors[a].positions.remote(ids[s]) for a, s in sel.items()}
        for a, s in sel.items():
            out[s] = ray.get(refs[a])
        return out


def render_views_ray(store_url: str, cams: list[Camera], indices: list[int], *, address: str | None = None,
                     n_actors: int | None = None, budget: ActorBudget | None = None, backend: str = "cpu",
                     view_batch: int = 8) -> list[RenderedView]:
    """One-shot ``RayExecutor.render_views`` (actors are freed afterwards)."""
    with RayExecutor(store_url, address=address, n_actors=n_actors, budget=budget, backend=backend,
                     view_batch=view_batch) as ex:
        return ex.render_views(cams, indices)
