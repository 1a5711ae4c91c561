"""Query views: which cameras are used, and a rendered view (image + max-weight map), made once per batch."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from qg_dist.cameras.model import Camera


@dataclass
class RenderedView:
    index: int  # position in the full camera list
    camera: Camera
    rgb: np.ndarray  # [H, W, 3] float32
    max_id: np.ndarray  # [H, W] int64 (input vertex order, -1 none)
    max_weight: np.ndarray  # [H, W] float32
    # [S, H, W] bool: the coverage masks of channels carried by the render pass (qg_dist.render.channels),
    # handed to the segmenter that asked for them and then dropped
    channel_masks: np.ndarray | None = None
    # where each tile drew (qg_dist.sortlast.drawn_blocks.DrawnBlocks; a tile store's render, else None):
    # a later label window reads only the tiles that drew inside it
    drawn: object | None = None
    _pixel_ids: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def name(self) -> str:
        return self.camera.name

    def pixel_ids(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(unique ids [k], valid pixel flat indices [m], inverse [m] into ids), computed once per view and
        shared by every query of a batch (the per-query vote count is then a bincount, no sort)."""
        if self._pixel_ids is None:
            self._pixel_ids = unique_inverse(self.max_id.ravel())
        return self._pixel_ids


def unique_inverse(flat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sorted unique ids [k] int64, flat indices [m] of the entries >= 0, inverse [m] into ids): what
    ``np.unique(flat[valid], return_inverse=True)`` gives. When the ids are below 8x the number of entries
    (a scene of up to a few million Gaussians seen at 512x512), through a dense count and rank table:
    O(ids + entries), ~10x faster than the sort."""
    flat = np.asarray(flat).ravel()
    valid = np.flatnonzero(flat >= 0)
    vals = flat[valid].astype(np.int64, copy=False)
    if len(vals) == 0:
        return np.zeros(0, np.int64), valid, np.zeros(0, np.int64)
    top = int(vals.max()) + 1
    if top > 8 * len(vals):
        ids, inv = np.unique(vals, return_inverse=True)
        return ids.astype(np.int64), valid, inv.ravel().astype(np.int64)
    seen = np.zeros(top, bool)
    seen[vals] = True
    ids = np.flatnonzero(seen)
    rank = np.cumsum(seen) - 1
    return ids, valid, rank[vals]


def is_held_out(index: int, holdout_every: int) -> bool:
    return holdout_every > 0 and index % holdout_every == 0


def query_view_indices(n_cameras: int, *, holdout_every: int = 8, limit: int = 0) -> list[int]:
    """Indices of the query views: all cameras but the held-out ones, thinned evenly to ``limit`` if > 0."""
    idx = [i for i in range(n_cameras) if not is_held_out(i, holdout_every)]
    if limit and limit < len(idx):
        idx = [idx[int(k)] for k in np.linspace(0, len(idx) - 1, limit).round().astype(int)]
    return idx
