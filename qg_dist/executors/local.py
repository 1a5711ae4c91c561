"""``LocalExecutor``: everything in this process, on any scene source (a scene in memory or a tile store
rendered tile by tile through its cache). Channels beyond one pass's worth are rendered in further passes;
a channels-only pass (``render_masks``) draws only the window its instances can reach
(qg_dist.sources.label_window)."""

from __future__ import annotations

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.config import Config
from qg_dist.executors.base import query_candidates
from qg_dist.query.pipeline import reduce_query
from qg_dist.query.views import RenderedView
from qg_dist.render.channels import CHANNELS_PER_PASS, ChannelSpec, coverage_masks
from qg_dist.sources.label_window import is_small, paste_masks, spec_window, tiles_in_window, window_camera


class LocalExecutor:
    name = "local"

    def __init__(self, source, cfg: Config, *, address: str | None = None):
        self.source = source
        self.backend = cfg.render.backend
        self.device = cfg.render.device if self.backend == "torch" else None
        self.views_rendered = 0
        self.mask_pixels = self.mask_frame_pixels = 0  # pixels channels-only passes drew / would have drawn

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        pass

    def _render(self, cam: Camera, channels: ChannelSpec | None, stats: dict | None = None, tiles=None,
                cull: bool = False):
        return self.source.render(cam, backend=self.backend, device=self.device, channels=channels, stats=stats,
                                  tiles=tiles, cull=cull)

    def render_views(self, cams: list[Camera], indices: list[int], *,
                     channels: ChannelSpec | None = None) -> list[RenderedView]:
        chunks = [] if channels is None else channels.chunks(CHANNELS_PER_PASS)
        out = []
        for i in indices:
            st: dict = {}
            r = self._render(cams[i], chunks[0] if chunks else None, st)
            drawn = st.get("drawn")  # a store's render: where each tile drew
            masks = None
            if chunks:
                masks = coverage_masks(r.feature, r.alpha, chunks[0].n)
                if len(chunks) > 1:
                    masks = np.concatenate([masks, self._window_masks(cams[i], chunks[1:], drawn)])
            out.append(RenderedView(i, cams[i], r.rgb, r.max_id, r.max_weight, masks, drawn=drawn))
            self.views_rendered += 1
        return out

    def render_masks(self, cams: list[Camera], indices: list[int], channels: ChannelSpec, *,
                     drawn: list | None = None) -> list[np.ndarray]:
        each = [None] * len(indices) if drawn is None else drawn
        return [self._window_masks(cams[i], channels.chunks(CHANNELS_PER_PASS), d) for i, d in zip(indices, each)]

    def _window_masks(self, cam: Camera, chunks: list[ChannelSpec], drawn=None) -> np.ndarray:
        """Each chunk's coverage masks, drawn only in the window its instances can reach (and from a
        store, only from the tiles that drew there when the view's ``drawn`` is known)."""
        parts = []
        for c in chunks:
            rect = spec_window(self.source, c, cam)
            self.mask_frame_pixels += cam.width * cam.height
            masks = None
            if rect is not None:
                self.mask_pixels += (rect[2] - rect[0]) * (rect[3] - rect[1])
                win = window_camera(cam, rect)
                r = self._render(win, c, tiles=tiles_in_window(drawn, rect), cull=is_small(cam, rect))
                masks = coverage_masks(r.feature, r.alpha, c.n)
            parts.append(paste_masks(masks, rect, cam, c.n))
        return np.concatenate(parts)

    def reduce(self, texts, cands, totals, cfg, *, multi=False, timings=None):
        views = sorted(totals)
        for text in texts:
            yield text, reduce_query(self.source.positions, text, query_candidates(text, cands, views), cfg,
                                     multi=multi, timings=timings)

    def report(self) -> dict:
        return {"executor": self.name, "views_rendered": self.views_rendered,
                "mask_pixels_drawn": self.mask_pixels, "mask_pixels_of_frames": self.mask_frame_pixels}
