"""Distributed execution on Ray: tile actors render partials, compositor tasks fold them front to back,
reducer tasks turn a query's candidates into instances.

    with RayExecutor(StoreSource.open("city.zarr"), cfg, address="auto") as ex:   # qg_dist.executors interface
        views = ex.render_views(cams, indices)      # list[RenderedView], the store's own render per camera

Modules: ``executor`` (the driver side), ``actors`` (tile actors and the compositor), ``reducer`` (reducer
tasks), ``budget`` (what each declares), ``memory`` (private-RSS sampling), ``faults`` (the test hook),
``deploy`` (names shared with deploy/). Ray is optional (the ``[ray]`` extra): importing this package does
not import ray.
"""
