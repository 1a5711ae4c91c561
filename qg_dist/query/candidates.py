"""One query's evidence per view: what a view shows whatever the query (``ViewTotals``), and the Gaussians
a query's mask in that view votes for (``ViewCandidates``). Sparse: a batch of many queries holds only what
each mask hit, so the candidates of every (query, view) of a city batch fit in memory and persist cheaply
(qg_dist/run/cache.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.query.consistency import ViewMask, view_mask
from qg_dist.query.lift import Votes, boundary_band, negative_weight
from qg_dist.query.views import RenderedView


@dataclass
class ViewTotals:
    """What one view shows whatever the query: the Gaussians winning its pixels, how many each wins, and
    (when the scene's centres were given) how far each pixel's winner lies from the camera."""

    ids: np.ndarray  # [k] int64 sorted
    total: np.ndarray  # [k] int64
    depth: np.ndarray | None = None  # [H, W] float16: winner_depth (the farthest winner's z of each 3x3)

    @classmethod
    def of_view(cls, v: RenderedView, positions=None) -> "ViewTotals":
        """``positions`` (qg_dist/query/positions.py): also the winners' depth (``winner_depth``)."""
        ids, _, inv = v.pixel_ids()
        depth = None if positions is None else winner_depth(v, positions)
        return cls(ids, np.bincount(inv, minlength=len(ids)).astype(np.int64), depth)


def winner_depth(v: RenderedView, positions) -> np.ndarray:
    """[H, W] float16: per pixel, the farthest camera-space z of the centres of the max-weight Gaussians of
    it and its 8 neighbours (inf where any of them shows nothing). What the mask-consistency stage asks of
    a view about a Gaussian it does not show: does what the view shows there lie in front of it
    (qg_dist/query/consistency.py)? The farthest of the 3x3: a surface seen at a grazing angle spans a depth
    range in one pixel (a pixel of a street 20 m away at 10 degrees spans 2% of its depth), so a Gaussian
    on it that lost its pixel to a nearer one of the same surface is not behind what the pixel's neighbours
    show; a wall behind a building is behind all of them; at an occluder's outline the pixels beyond it
    decide. Half precision (a relative error below 0.05%, depths up to 65 km): 2 bytes a pixel for every
    view a session keeps."""
    from scipy.ndimage import maximum_filter

    ids, valid, inv = v.pixel_ids()
    z = np.full(v.max_id.size, np.inf, np.float32)
    if len(ids):
        z[valid] = v.camera.depth(positions.take(ids))[inv]
    far = maximum_filter(z.reshape(v.max_id.shape), size=3, mode="nearest")
    return far.astype(np.float16)


@dataclass
class ViewCandidates:
    """One query's evidence in one view: the Gaussians its mask's pixels vote for, with their pixel counts,
    the pixels they win in the mask's boundary band (no evidence either way, qg_dist/query/lift.py), and the
    (degraded) mask, bit-packed. Sparse: a batch of many queries holds only what each mask hit."""

    index: int  # camera index of the view
    in_ids: np.ndarray  # [m] int64 sorted: Gaussians winning >= 1 mask pixel
    in_count: np.ndarray  # [m] int64 mask pixels each wins
    mask_bits: np.ndarray  # np.packbits of the [H, W] mask
    shape: tuple[int, int]
    totals: ViewTotals
    near_ids: np.ndarray | None = None  # [b] int64 sorted: Gaussians winning >= 1 pixel of the band
    near_count: np.ndarray | None = None  # [b] int64 band pixels each wins
    against: float = 1.0  # weight of the pixels outside the mask as evidence (lift.negative_weight)
    camera: Camera | None = None  # the view's camera (the mask-consistency stage projects into it)
    band: int = 0  # the boundary band the votes were counted with

    @classmethod
    def of_view(cls, v: RenderedView, mask: np.ndarray, totals: ViewTotals | None = None, *,
                band: int = 0) -> "ViewCandidates":
        if v.max_id.shape != mask.shape:
            raise ValueError(f"mask shape {mask.shape} differs from the max-weight map's {v.max_id.shape}")
        ids, valid, inv = v.pixel_ids()
        inside = np.bincount(inv, weights=mask.ravel()[valid], minlength=len(ids)).astype(np.int64)
        nz = inside > 0
        near = np.bincount(inv, weights=boundary_band(mask, band).ravel()[valid], minlength=len(ids)).astype(np.int64)
        nb = near > 0
        return cls(v.index, ids[nz], inside[nz], np.packbits(mask.ravel()), mask.shape,
                   totals or ViewTotals.of_view(v), ids[nb], near[nb], negative_weight(mask, band), v.camera, band)

    @property
    def mask(self) -> np.ndarray:
        h, w = self.shape
        return np.unpackbits(self.mask_bits, count=h * w).reshape(h, w).astype(bool)

    @property
    def has_mask(self) -> bool:
        return bool(self.mask_bits.any())

    def view_mask(self, depth_margin: float | None = None) -> ViewMask:
        """The mask as the consistency stage sees it (qg_dist/query/consistency.py); ``depth_margin``: the
        relative depth margin by which what the view shows must lie in front of a Gaussian it does not show
        for its out vote there to be dropped (None: no such test; nor without the view's depth)."""
        depth = self.totals.depth if depth_margin is not None else None
        if self.camera is None:
            raise ValueError(f"view {self.index}: candidates without their camera")
        made = getattr(self, "grown_crop", None)  # set by run/fastlift.py: the mask and its band on its box
        if made is not None:
            (r0, r1, c0, c1), bits = made
            grown = np.zeros(self.shape, bool)  # = mask | boundary_band(mask, band): the band lies inside the box
            grown[r0:r1, c0:c1] = np.unpackbits(bits, count=(r1 - r0) * (c1 - c0)).reshape(r1 - r0, c1 - c0)
            return ViewMask(self.camera, grown, float(self.against), self.in_ids, self.totals.ids, depth,
                            float(depth_margin or 0.0))
        return view_mask(self.camera, self.mask, self.band, self.against, self.in_ids, self.totals.ids,
                         depth=depth, margin=float(depth_margin or 0.0))

    def votes(self) -> Votes:
        """Pixels each Gaussian the view sees wins inside the mask, and outside it beyond the boundary band
        (lift.view_votes) weighted by ``against``."""
        inside = np.zeros(len(self.totals.ids), np.int64)
        inside[np.searchsorted(self.totals.ids, self.in_ids)] = self.in_count
        outside = self.totals.total - inside
        near = self.near_ids if self.near_ids is not None else np.zeros(0, np.int64)
        if len(near):
            outside[np.searchsorted(self.totals.ids, near)] -= self.near_count
        return Votes(self.totals.ids, inside, outside * self.against)
