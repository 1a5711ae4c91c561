"""One mask's candidates in a view in O(mask) time: what ``ViewCandidates.of_view`` gives, computed on the
mask's bounding box instead of the whole view.

    c = candidates_of_mask(view, mask, totals, band=6)   # == ViewCandidates.of_view(view, mask, totals, band=6)

``of_view`` counts every valid pixel of the view twice (inside the mask, inside its boundary band) and grows
and erodes the whole frame ``band`` times: ~7 ms for an empty 960x540 mask, ~10 ms for a small one, paid by
every (query, view) pair: most of a batch's lift time (20 queries x 24 views), and most of a warm query
in a resident service (qg serve), whose object shows in a few of its views. The query run's ``Lifter``
uses this. Here:

* an empty mask has no votes and its negative weight is 0 (1 with no band): no pixel is looked at beyond
  the ``any()`` that finds it empty;
* otherwise the boundary band and the erosions of ``negative_weight`` (qg_dist/query/lift.py) run on the
  mask's bounding box grown by ``band + 1`` pixels (clipped at the frame). Both are local: a pixel's band
  membership depends on the mask within ``band`` pixels of it, an erosion step looks one pixel around, and
  the crop's own edge lies at least one pixel outside the mask except where it is the frame's edge, which
  the full-frame functions treat the same way. So the crop gives the same band and the same weight;
* the votes are ``np.unique`` of the max-weight ids under the mask's and the band's pixels.

Equal to ``of_view`` field by field (tests/test_serve_warm.py checks random masks, bands and masks on the
frame's edge against it). Cost O(box area * log band + mask log mask) per view.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from qg_dist.query.candidates import ViewCandidates, ViewTotals
from qg_dist.query.lift import boundary_band, negative_weight
from qg_dist.query.views import RenderedView

_EMPTY = np.zeros(0, np.int64)
_I32 = 1 << 31
_FIELDS = {f.name for f in dataclasses.fields(ViewCandidates)}


def _counts(ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sorted unique ids >= 0, how many times each occurs) of an id array."""
    ids = ids[ids >= 0]
    if not len(ids):
        return _EMPTY, _EMPTY
    if int(ids.max()) < _I32:  # the sort of 32-bit keys moves half the bytes (1.5x faster on a building's mask)
        u, c = np.unique(ids.astype(np.int32), return_counts=True)
        return u.astype(np.int64), c.astype(np.int64)
    u, c = np.unique(ids.astype(np.int64, copy=False), return_counts=True)
    return u, c.astype(np.int64)


def candidates_of_mask(v: RenderedView, mask: np.ndarray, totals: ViewTotals | None = None, *,
                       band: int = 0) -> ViewCandidates:
    """``ViewCandidates.of_view(v, mask, totals, band=band)``, in time O(box * log band + mask log mask)."""
    mask = np.asarray(mask, bool)
    if v.max_id.shape != mask.shape:
        raise ValueError(f"mask shape {mask.shape} differs from the max-weight map's {v.max_id.shape}")
    totals = totals or ViewTotals.of_view(v)
    bits = np.packbits(mask.ravel())
    rows = np.flatnonzero(mask.any(axis=1))
    if not len(rows):
        return _make(v, _EMPTY, _EMPTY, bits, mask.shape, totals, _EMPTY, _EMPTY, negative_weight(mask, band), band)
    cols = np.flatnonzero(mask[rows[0]:rows[-1] + 1].any(axis=0))
    g = max(int(band), 0) + 1
    h, w = mask.shape
    r0, r1 = max(rows[0] - g, 0), min(rows[-1] + 1 + g, h)
    c0, c1 = max(cols[0] - g, 0), min(cols[-1] + 1 + g, w)
    crop, ids = mask[r0:r1, c0:c1], v.max_id[r0:r1, c0:c1]
    in_ids, in_count = _counts(ids[crop])
    near = boundary_band(crop, band)
    near_ids, near_count = _counts(ids[near])
    c = _make(v, in_ids, in_count, bits, mask.shape, totals, near_ids, near_count, negative_weight(crop, band), band)
    c.grown_crop = ((r0, r1, c0, c1), np.packbits(crop | near))  # the mask with its band on its box, for view_mask()
    return c


def _make(v, in_ids, in_count, bits, shape, totals, near_ids, near_count, against, band) -> ViewCandidates:
    """A ViewCandidates with the fields ``of_view`` sets (the view's camera and band where it has them)."""
    extra = {k: val for k, val in (("camera", v.camera), ("band", int(band))) if k in _FIELDS}
    return ViewCandidates(v.index, in_ids, in_count, bits, shape, totals, near_ids, near_count, against, **extra)
