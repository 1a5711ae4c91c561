"""The ``Executor`` interface: render query views of a scene source, reduce queries over their candidates.

    with executor_class(cfg.run.executor)(source, cfg, address=None) as ex:
        views = ex.render_views(cams, [1, 2, 3], channels=spec)   # RenderedView, channel masks with them
        masks = ex.render_masks(cams, [4], spec)                   # channels only: [S, H, W] bool per view
        for text, result in ex.reduce(texts, cands, totals, cfg.query, multi=False, timings={}):
            ...
    ex.report()                                                    # what it did, for run.json

Every executor gives the same views (the render equals the source's own, within the rasterizer's float32
rounding for sort-last renders) and the same instances: tests/test_executors.py runs each through one
contract. Views come back in the order asked; ``reduce`` yields in any order. An executor is a context
manager: what it starts (Ray actors) lives from the first render to ``close``.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Protocol

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.config import QueryConfig
from qg_dist.query.candidates import ViewCandidates, ViewTotals
from qg_dist.query.pipeline import QueryResult
from qg_dist.query.views import RenderedView
from qg_dist.render.channels import ChannelSpec


class Executor(Protocol):
    name: str

    def render_views(self, cams: list[Camera], indices: list[int], *,
                     channels: ChannelSpec | None = None) -> list[RenderedView]:
        """The views of ``cams[i]`` for i in ``indices``; with ``channels``, each view's ``channel_masks``
        [channels.n, H, W] (the coverage masks of the blended channels)."""

    def render_masks(self, cams: list[Camera], indices: list[int], channels: ChannelSpec, *,
                     drawn: list | None = None) -> list[np.ndarray]:
        """Only the channels' coverage masks, [channels.n, H, W] bool per view (views already rendered),
        drawn in the window the channels' instances can reach; ``drawn``: per view, where its tiles drew
        (``RenderedView.drawn``; None where not recorded), so that only the tiles drawing inside the
        window are read."""

    def reduce(self, texts: list[str], cands: dict[tuple[str, int], ViewCandidates], totals: dict[int, ViewTotals],
               cfg: QueryConfig, *, multi: bool = False,
               timings: dict | None = None) -> Iterator[tuple[str, QueryResult]]:
        """(text, QueryResult) per query, from its candidates in the views ``sorted(totals)``."""

    def report(self) -> dict:
        """What the executor did (actors, their memory), for run.json."""

    def close(self) -> None: ...

    def __enter__(self): ...

    def __exit__(self, *exc) -> None: ...


def query_candidates(text: str, cands: dict, views: list[int]) -> list[ViewCandidates]:
    """One query's candidates in view order."""
    return [cands[(text, i)] for i in views]
