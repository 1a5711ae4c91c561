"""A loaded tile cut down to the rows that can reach one (small) image: for label windows.

A window of a view (qg_dist.sources.label_window) is often a few hundred pixels, where preparing a whole
tile's rows for the rasterizer (qg_dist.sortlast.drawn, ~0.1 s per 160k rows) costs far more than drawing
them. ``cull_tile`` keeps the own and ghost rows whose per-Gaussian box (the same conservative bound as
``footprint_fast``: centre +- 3 j s_max / z + margin, at depth > 0.2) meets the image, in their order, so
every pixel gets the same sequence of Gaussians and the same value as from the whole tile; callers
evaluate a channel spec on the cut tile (fewer ghost labels to look up).

    sub, rows = cull_tile(tile, cam)   # a Tile of the rows that can reach cam's image (None: none can),
                                       # rows: their positions in (own rows, then ghost rows)
"""

from __future__ import annotations

import numpy as np
from numba import njit

from qg_dist.cameras.model import Camera
from qg_dist.render.project import Z_NEAR
from qg_dist.sortlast.footprint import FOOTPRINT_MARGIN, jacobian_bound
from qg_dist.store.tile import Tile


@njit(cache=True)
def _hits(pos, log_scales, cam, k3, margin):
    """bool [n]: the rows whose box meets the image; cam = R (9), t (3), fx, fy, ppx, ppy, W, H."""
    n = pos.shape[0]
    out = np.zeros(n, np.bool_)
    W, H = cam[16], cam[17]
    for i in range(n):
        px, py, pz = np.float64(pos[i, 0]), np.float64(pos[i, 1]), np.float64(pos[i, 2])
        z = cam[6] * px + cam[7] * py + cam[8] * pz + cam[11]
        if not (z > Z_NEAR):
            continue
        s = max(np.float64(log_scales[i, 0]), np.float64(log_scales[i, 1]), np.float64(log_scales[i, 2]))
        x = cam[0] * px + cam[1] * py + cam[2] * pz + cam[9]
        y = cam[3] * px + cam[4] * py + cam[5] * pz + cam[10]
        r = k3 * np.exp(s) / z + margin
        u = cam[12] * x / z + cam[14] - 0.5
        v = cam[13] * y / z + cam[15] - 0.5
        out[i] = u + r >= 0 and u - r <= W - 1 and v + r >= 0 and v - r <= H - 1
    return out


def splat_hits(positions: np.ndarray, log_scales: np.ndarray, cam: Camera) -> np.ndarray:
    """bool [n]: rows (``positions`` [n, 3], ``log_scales`` [n, 3]) whose conservative box meets the image."""
    if len(positions) == 0:
        return np.zeros(0, bool)
    camv = np.concatenate([np.asarray(cam.R, np.float64).reshape(9), np.asarray(cam.t, np.float64),
                           [cam.fx, cam.fy, cam.ppx, cam.ppy, float(cam.width), float(cam.height)]])
    return _hits(np.ascontiguousarray(positions), np.ascontiguousarray(log_scales), camv,
                 3.0 * jacobian_bound(cam), FOOTPRINT_MARGIN)


def splat_hits_reference(positions: np.ndarray, log_scales: np.ndarray, cam: Camera) -> np.ndarray:
    """``splat_hits`` in plain numpy (the slow reference the tests compare it with)."""
    p = np.asarray(positions, np.float64) @ np.asarray(cam.R, np.float64).T + np.asarray(cam.t, np.float64)
    z = p[:, 2]
    front = z > Z_NEAR
    with np.errstate(divide="ignore", invalid="ignore"):
        r = 3.0 * jacobian_bound(cam) * np.exp(np.asarray(log_scales, np.float64).max(axis=1)) / z + FOOTPRINT_MARGIN
        u = cam.fx * p[:, 0] / z + cam.ppx - 0.5
        v = cam.fy * p[:, 1] / z + cam.ppy - 0.5
        inside = (u + r >= 0) & (u - r <= cam.width - 1) & (v + r >= 0) & (v - r <= cam.height - 1)
    return front & inside


def cull_tile(tile: Tile, cam: Camera) -> tuple[Tile | None, np.ndarray]:
    """(the Tile of ``tile``'s rows that can reach ``cam``'s image or None when none can, their positions in
    the tile's own rows then ghost rows)."""
    own = np.flatnonzero(splat_hits(tile.scene.positions, tile.scene.scales, cam))
    g = tile.ghosts
    gh = np.zeros(0, np.int64) if g is None or len(g) == 0 else np.flatnonzero(splat_hits(g.positions, g.scales, cam))
    if len(own) == 0 and len(gh) == 0:
        return None, np.zeros(0, np.int64)
    sub = Tile(tile.id, tile.scene.subset(own), tile.source_index[own],
               None if tile.labels is None else tile.labels[own],
               ghosts=None if g is None else g.subset(gh),
               ghost_index=None if tile.ghost_index is None else tile.ghost_index[gh],
               ghost_labels=None if tile.ghost_labels is None else tile.ghost_labels[gh],
               shared=None if tile.shared is None else tile.shared[own], clip_lo=tile.clip_lo, clip_hi=tile.clip_hi,
               part=True)
    return sub, np.concatenate([own, len(tile) + gh])
