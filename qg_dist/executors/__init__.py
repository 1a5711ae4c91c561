"""Executors: where the query views are rendered and the queries reduced (base.py has the interface).

    LocalExecutor   in this process, on any scene source (qg_dist/executors/local.py)
    RayExecutor     tile actors, compositor and reducer tasks on a Ray cluster, for a tile store
                    (qg_dist/distributed/executor.py)

``EXECUTORS`` maps ``run.executor`` to the class (imported when chosen: Ray stays optional).
"""

from __future__ import annotations

import importlib

from qg_dist.executors.base import Executor

EXECUTORS = {"local": "qg_dist.executors.local:LocalExecutor", "ray": "qg_dist.distributed.executor:RayExecutor"}


def executor_class(name: str):
    module, _, cls = EXECUTORS[name].partition(":")
    return getattr(importlib.import_module(module), cls)


__all__ = ["EXECUTORS", "Executor", "executor_class"]
