"""``LocalExecutor``: everything in this process, on any scene source (a scene in memory or a tile store
rendered tile by tile through its cache). Channels beyond one pass's worth are rendered in further passes."""

from __future__ import annotations

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.config import Config
from qg_dist.executors.base import query_candidates
from qg_dist.query.pipeline import reduce_query
from qg_dist.query.views import RenderedView
from qg_dist.render.channels import CHANNELS_PER_PASS, ChannelSpec, coverage_masks


class LocalExecutor:
    name = "local"

    def __init__(self, source, cfg: Config, *, address: str | None = None):
        self.source = source
        self.backend = cfg.render.backend
        self.device = cfg.render.device if self.backend == "torch" else None
        self.views_rendered = 0

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        pass

    def _render(self, cam: Camera, channels: ChannelSpec | None):
        return self.source.render(cam, backend=self.backend, device=self.device, channels=channels)

    def render_views(self, cams: list[Camera], indices: list[int], *,
                     channels: ChannelSpec | None = None) -> list[RenderedView]:
        chunks = [] if channels is None else channels.chunks(CHANNELS_PER_PASS)
        out = []
        for i in indices:
            r = self._render(cams[i], chunks[0] if chunks else None)
            masks = None
            if chunks:
                masks = coverage_masks(r.feature, r.alpha, chunks[0].n)
                if len(chunks) > 1:
                    masks = np.concatenate([masks, self._masks(cams[i], chunks[1:])])
            out.append(RenderedView(i, cams[i], r.rgb, r.max_id, r.max_weight, masks))
            self.views_rendered += 1
        return out

    def _masks(self, cam: Camera, chunks: list[ChannelSpec]) -> np.ndarray:
        parts = []
        for c in chunks:
            r = self._render(cam, c)
            parts.append(coverage_masks(r.feature, r.alpha, c.n))
        return np.concatenate(parts)

    def render_masks(self, cams: list[Camera], indices: list[int], channels: ChannelSpec) -> list[np.ndarray]:
        return [self._masks(cams[i], channels.chunks(CHANNELS_PER_PASS)) for i in indices]

    def reduce(self, texts, cands, totals, cfg, *, multi=False, timings=None):
        views = sorted(totals)
        for text in texts:
            yield text, reduce_query(self.source.positions, text, query_candidates(text, cands, views), cfg,
                                     multi=multi, timings=timings)

    def report(self) -> dict:
        return {"executor": self.name, "views_rendered": self.views_rendered}
