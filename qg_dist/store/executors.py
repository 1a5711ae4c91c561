"""Where the tasks of an import run: in this process, one after another, or as Ray tasks.

Both executors have one method, ``map(fn, jobs, *, memory=None, progress=None)``: the results of
``fn(job)`` in the order of ``jobs``. ``fn`` is a module-level function of :mod:`qg_dist.store.part_tiles`
and every job pickles small (paths, URLs, small arrays), so a Ray worker anywhere on the cluster can run
it as long as it reaches the store's URL and the scene's path.

``RayTasks`` declares ``num_cpus=1`` and the ``memory`` the caller estimates for each task (Ray then
runs no more tasks on a node than its memory holds), retries a task whose worker died (every task is
idempotent: it saves its result in the spill and re-running it rewrites the same tiles) and reports each
result as it arrives.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Protocol

TaskProgress = Callable[[object, object], None]  # (job, its result)


class ImportExecutor(Protocol):
    name: str

    def map(self, fn: Callable, jobs: Sequence, *, memory: int | None = None,
            progress: TaskProgress | None = None) -> list: ...


class LocalTasks:
    """Run every task in this process, in order."""

    name = "local"

    def map(self, fn: Callable, jobs: Sequence, *, memory: int | None = None,
            progress: TaskProgress | None = None) -> list:
        out = []
        for job in jobs:
            out.append(fn(job))
            if progress:
                progress(job, out[-1])
        return out


class RayTasks:
    """Run tasks on a Ray cluster: ``address`` as ``ray.init`` takes it ("auto": the running cluster,
    "ray://HOST:10001", ...). None: Ray already initialised in this process, else the cluster of the Ray
    job this runs in (``RAY_ADDRESS``), else a new local instance (never another user's cluster that
    happens to run on this machine)."""

    name = "ray"

    def __init__(self, address: str | None = None, *, max_retries: int = 2):
        try:
            import ray
        except ImportError:  # pragma: no cover - the [ray] extra
            from qg_dist.errors import QGInputError

            raise QGInputError(None, "--executor ray needs Ray: pip install 'qg-dist[ray]'") from None
        self.ray = ray
        self.address = address
        self.max_retries = int(max_retries)

    def map(self, fn: Callable, jobs: Sequence, *, memory: int | None = None,
            progress: TaskProgress | None = None) -> list:
        ray = self.ray
        if not jobs:
            return []
        if not ray.is_initialized():  # first use: nothing starts for an import that is up to date
            address = self.address or (None if os.environ.get("RAY_ADDRESS") else "local")
            ray.init(address=address, log_to_driver=False)
        opts: dict = {"num_cpus": 1, "max_retries": self.max_retries}
        if memory:
            opts["memory"] = int(memory)
        remote = ray.remote(fn).options(**opts)
        refs = [remote.remote(job) for job in jobs]
        where = {ref: i for i, ref in enumerate(refs)}
        out: list = [None] * len(refs)
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                i = where[ref]
                out[i] = ray.get(ref)
                if progress:
                    progress(jobs[i], out[i])
        return out


def make_executor(name: str = "local", *, address: str | None = None) -> ImportExecutor:
    if name == "local":
        return LocalTasks()
    if name == "ray":
        return RayTasks(address)
    from qg_dist.errors import QGInputError

    raise QGInputError(None, f"--executor must be local or ray, got {name!r}")
