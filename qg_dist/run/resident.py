"""The parts of a query session made to stay (``QuerySession(..., resident=True)``, what qg serve holds).

A batch job renders, segments and persists view batch by view batch, keeping a bounded working set. A
service answers query after query on the same views, so what it pays per query is what is left once
everything that does not depend on the query is made once:

* views: all of them stay in memory (``ViewStore`` with no budget: 24 bytes per pixel per view);
* each view's segmenter input (``SegView``) is made once and kept; its image, the 8-bit render as float
  (what ``Lifter.lift`` gives a segmenter), only when a segmenter first looks at it (``LazySegView``): the
  annotations segmenter never does, an image segmenter pays it once per view, not once per query;
* candidates of a (query, view) pair (made in O(mask) by ``Lifter``, qg_dist/run/fastlift.py) stay in
  memory (an LRU of ``keep_bytes``), not in the run cache: at ~1 ms a view they cost less to make again
  than to read back.

The label channels an annotations query needs are made ahead by ``QuerySession.warm`` (every set its
vocabulary names, carried by one render pass per view), so a warm text query renders nothing.
"""

from __future__ import annotations

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.query.views import RenderedView
from qg_dist.run.lift import Lifter
from qg_dist.segment.base import SegView
from qg_dist.util.images import to_uint8
from qg_dist.util.lru import LRU

KEEP_CANDIDATES = 256 << 20


class LazySegView(SegView):
    """A ``SegView`` whose image (the view's render as 8-bit, as float in [0, 1]) is made on first access."""

    def __init__(self, view: RenderedView):
        self.name, self.camera, self.index = view.name, view.camera, view.index
        self._view: RenderedView | None = view
        self._image: np.ndarray | None = None

    @property
    def image(self) -> np.ndarray:
        if self._image is None:
            self._image = to_uint8(self._view.rgb).astype(np.float32) / np.float32(255.0)
            self._view = None
        return self._image


def _cand_bytes(c) -> int:
    grown = getattr(c, "grown_crop", None)  # run/fastlift.py: the grown mask's bits on its box
    return int(c.in_ids.nbytes + c.in_count.nbytes + c.mask_bits.nbytes + c.near_ids.nbytes
               + c.near_count.nbytes + (grown[1].nbytes if grown is not None else 0))


class ResidentLifter(Lifter):
    """``Lifter`` for a resident session: SegViews kept per view, candidates made by ``candidates_of_mask``
    and kept in memory (see the module docstring)."""

    def __init__(self, segmenter, run_cache, seg_key: str, *, band: int = -1, positions=None,
                 keep_bytes: int = KEEP_CANDIDATES):
        super().__init__(segmenter, run_cache, seg_key, band=band, positions=positions)
        self._segviews: dict[int, LazySegView] = {}
        self._cands = LRU(keep_bytes, size=_cand_bytes)

    def load(self, texts: list[str], cams: list[Camera], indices: list[int], cands: dict) -> list[int]:
        todo = []
        for i in indices:
            got = [self._cands.peek((q, i)) for q in texts]
            if i not in self.totals or any(g is None for g in got):
                todo.append(i)
                continue
            for q, g in zip(texts, got):
                cands[(q, i)] = g
        return todo

    def segview(self, v: RenderedView) -> LazySegView:
        sv = self._segviews.get(v.index)
        if sv is None:
            sv = self._segviews[v.index] = LazySegView(v)
        return sv

    def segviews(self, views: list[RenderedView]) -> list[LazySegView]:
        return [self.segview(v) for v in views]

    def keep(self, text: str, v: RenderedView, c) -> None:
        self._cands.put((text, v.index), c)

    def forget(self) -> None:
        """Drop the kept candidates (the next query makes them afresh, as a new one does)."""
        self._cands.clear()
