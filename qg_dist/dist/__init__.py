"""Distributed execution on Ray: tile actors render partials, a compositor folds them front to back.

    with RayExecutor("city.zarr", address="auto") as ex:
        views = ex.render_views(cams, indices)      # list[RenderedView], same as render_store per camera
        xyz = ex.resolve_positions(ids)             # [n, 3] float32, through the actors that own the ids
    views = render_views_ray("city.zarr", cams, indices)   # one-shot

Ray is optional (the ``[ray]`` extra): importing this package does not import ray.
"""

from qg_dist.dist.budget import ActorBudget
from qg_dist.dist.executor import RayExecutor, render_views_ray

__all__ = ["ActorBudget", "RayExecutor", "render_views_ray"]
