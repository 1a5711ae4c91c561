"""Sort-last compositing: the associative front-to-back fold of render partials.

``over(front, back)`` (same pixel grid) is, per pixel::

    C = C_f + T_f C_b     D = D_f + T_f D_b     F = F_f + T_f F_b     T = T_f T_b
    m = max(m_f, T_f m_b), id = id_b where T_f m_b > m_f else id_f      (ties: the front keeps it)

``T_f m_b`` is the weight the back's best Gaussian has in the whole blend (its alpha times the
transmittance in front of it), so the fold reproduces a single-pass render of the union, given that all
of the front's Gaussians come before all of the back's at that pixel. ``over`` is associative (exactly
in real arithmetic: products and sums reassociate; in floating point to rounding), with the empty
partial (C = 0, T = 1, m = 0, id = -1) as identity, so partials can be merged in any tree shape as long
as the left-to-right order is kept. Placed partials (``TilePartial``, a pixel rect) merge by padding
both to the union rect with the identity.

Notes: ``FrontToBack`` folds placed partials into one full-frame float64 accumulator in place: memory
one frame (~ (48 + 8 F) bytes per pixel), time O(rect pixels) per partial.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from qg_dist.render.types import RenderPartial
from qg_dist.sortlast.rects import Rect, union_rect


@dataclass
class TilePartial:
    tile: int  # tile id (-1 for a merge of several)
    rect: Rect
    partial: RenderPartial  # arrays of shape [y1 - y0, x1 - x0, ...]


def empty_partial(height: int, width: int, n_features: int | None = None, dtype=np.float32) -> RenderPartial:
    """The identity of ``over``: nothing rendered."""
    return RenderPartial(
        color=np.zeros((height, width, 3), dtype),
        transmittance=np.ones((height, width), dtype),
        depth=np.zeros((height, width), dtype),
        max_weight=np.zeros((height, width), dtype),
        max_id=np.full((height, width), -1, np.int64),
        feature=None if n_features is None else np.zeros((height, width, n_features), dtype),
    )


def over(front: RenderPartial, back: RenderPartial) -> RenderPartial:
    """``front`` composited over ``back`` (same shape)."""
    if front.color.shape != back.color.shape:
        raise ValueError(f"partials of shapes {front.color.shape} and {back.color.shape}")
    if (front.feature is None) != (back.feature is None):
        raise ValueError("one partial has features and the other not")
    tf = front.transmittance
    mb = tf * back.max_weight
    take = mb > front.max_weight
    return RenderPartial(
        color=front.color + tf[..., None] * back.color,
        transmittance=tf * back.transmittance,
        depth=front.depth + tf * back.depth,
        max_weight=np.where(take, mb, front.max_weight),
        max_id=np.where(take, back.max_id, front.max_id),
        feature=None if front.feature is None else front.feature + tf[..., None] * back.feature,
    )


def _pad(p: RenderPartial, rect: Rect, to: Rect) -> RenderPartial:
    if rect == to:
        return p
    h, w = to[3] - to[1], to[2] - to[0]
    out = empty_partial(h, w, None if p.feature is None else p.feature.shape[-1], p.color.dtype)
    win = np.s_[rect[1] - to[1]: rect[3] - to[1], rect[0] - to[0]: rect[2] - to[0]]
    out.color[win] = p.color
    out.transmittance[win] = p.transmittance
    out.depth[win] = p.depth
    out.max_weight[win] = p.max_weight
    out.max_id[win] = p.max_id
    if p.feature is not None:
        out.feature[win] = p.feature
    return out


def over_placed(front: TilePartial, back: TilePartial) -> TilePartial:
    """``over`` for placed partials: the result covers the union of both rects."""
    u = union_rect(front.rect, back.rect)
    return TilePartial(-1, u, over(_pad(front.partial, front.rect, u), _pad(back.partial, back.rect, u)))


def paste(tp: TilePartial | None, height: int, width: int) -> RenderPartial:
    """A placed partial as a full-frame partial (identity outside its rect)."""
    if tp is None:
        return empty_partial(height, width)
    return _pad(tp.partial, tp.rect, (0, 0, width, height))


class FrontToBack:
    """Fold placed partials, nearest first, into one full-frame image (float64 accumulation)."""

    def __init__(self, height: int, width: int):
        self.height, self.width = height, width
        self.acc = empty_partial(height, width, None, np.float64)
        self.n_added = 0

    def add(self, tp: TilePartial | None) -> None:
        """Composite ``tp`` behind everything added so far (None: a skipped tile)."""
        if tp is None:
            return
        x0, y0, x1, y1 = tp.rect
        if not (0 <= x0 <= x1 <= self.width and 0 <= y0 <= y1 <= self.height):
            raise ValueError(f"rect {tp.rect} outside the {self.width}x{self.height} image")
        p, a = tp.partial, self.acc
        win = np.s_[y0:y1, x0:x1]
        if p.feature is not None and a.feature is None:
            if self.n_added:
                raise ValueError("features appeared after partials without them")
            a.feature = np.zeros((self.height, self.width, p.feature.shape[-1]))
        elif p.feature is None and a.feature is not None:
            raise ValueError("a partial without features after partials with them")
        t = a.transmittance[win]
        a.color[win] += t[..., None] * p.color
        a.depth[win] += t * p.depth
        if p.feature is not None:
            a.feature[win] += t[..., None] * p.feature
        mb = t * p.max_weight
        take = mb > a.max_weight[win]
        a.max_weight[win] = np.where(take, mb, a.max_weight[win])
        a.max_id[win] = np.where(take, p.max_id, a.max_id[win])
        a.transmittance[win] = t * p.transmittance
        self.n_added += 1

    def result(self) -> RenderPartial:
        a = self.acc
        f32 = np.float32
        return RenderPartial(a.color.astype(f32), a.transmittance.astype(f32), a.depth.astype(f32),
                             a.max_weight.astype(f32), a.max_id.copy(),
                             None if a.feature is None else a.feature.astype(f32))


def composite(partials: Iterable[TilePartial | None], height: int, width: int) -> RenderPartial:
    """Fold ``partials`` given front to back (None entries are skipped tiles) into a full-frame partial."""
    acc = FrontToBack(height, width)
    for tp in partials:
        acc.add(tp)
    return acc.result()
