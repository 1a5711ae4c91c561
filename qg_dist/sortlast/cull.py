"""A loaded tile cut down to the rows that can reach one (small) image: for label windows.

A window of a view (qg_dist.sources.label_window) is often a few hundred pixels, where preparing a whole
tile's rows for the rasterizer (qg_dist.sortlast.drawn, ~0.1 s per 160k rows) costs far more than drawing
them. ``cull_tile`` keeps the own and ghost rows whose per-Gaussian box (``splat_box``, the bound
``footprint_fast`` uses: centre +- 3 j s_max / z + margin, at depth > 0.2) meets the image, in their
order, so every pixel gets the same sequence of Gaussians and the same value as from the whole tile; callers
evaluate a channel spec on the cut tile (fewer ghost labels to look up).

    sub = cull_tile(tile, cam)   # a Tile of the rows that can reach cam's image (None: none can)
"""

from __future__ import annotations

import numpy as np
from numba import njit

from qg_dist.cameras.model import Camera
from qg_dist.sortlast.footprint import FOOTPRINT_MARGIN, camera_vector, jacobian_bound, splat_box
from qg_dist.store.tile import Tile


@njit(cache=True)
def _hits(pos, log_scales, cam, k3, margin):
    """bool [n]: the rows whose ``splat_box`` meets the image (log scales: the largest taken, then exp)."""
    out = np.zeros(pos.shape[0], np.bool_)
    for i in range(pos.shape[0]):
        s = max(np.float64(log_scales[i, 0]), np.float64(log_scales[i, 1]), np.float64(log_scales[i, 2]))
        out[i] = splat_box(pos, i, np.exp(s), cam, k3, margin)[0]
    return out


def splat_hits(positions: np.ndarray, log_scales: np.ndarray, cam: Camera) -> np.ndarray:
    """bool [n]: rows (``positions`` [n, 3], ``log_scales`` [n, 3]) whose conservative box meets the image
    (``splat_boxes(...)[0]``, the numpy reference the tests compare it with)."""
    if len(positions) == 0:
        return np.zeros(0, bool)
    return _hits(np.ascontiguousarray(positions), np.ascontiguousarray(log_scales), camera_vector(cam),
                 3.0 * jacobian_bound(cam), FOOTPRINT_MARGIN)


def cull_tile(tile: Tile, cam: Camera) -> Tile | None:
    """The Tile of ``tile``'s own and ghost rows that can reach ``cam``'s image (None when none can)."""
    own = np.flatnonzero(splat_hits(tile.scene.positions, tile.scene.scales, cam))
    g = tile.ghosts
    gh = np.zeros(0, np.int64) if g is None or len(g) == 0 else np.flatnonzero(splat_hits(g.positions, g.scales, cam))
    if len(own) == 0 and len(gh) == 0:
        return None
    return Tile(tile.id, tile.scene.subset(own), tile.source_index[own],
               None if tile.labels is None else tile.labels[own],
               ghosts=None if g is None else g.subset(gh),
               ghost_index=None if tile.ghost_index is None else tile.ghost_index[gh],
               ghost_labels=None if tile.ghost_labels is None else tile.ghost_labels[gh],
               shared=None if tile.shared is None else tile.shared[own], clip_lo=tile.clip_lo, clip_hi=tile.clip_hi,
               part=True)
