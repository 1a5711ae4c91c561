"""What a loaded tile draws, prepared once and reused by every view that reaches it.

    d = drawn_tile(tile)           # memoised on the tile: rows, ids, clip flags, CPU activations, footprints
    d.footprint(cam)               # conservative pixel rect of everything the tile can put in the image

The drawn rows (own Gaussians and ghost copies, in source-id order so depth ties break like the single
pass) is a copy of the tile's rows; the numba rasterizer's activations (``PreparedScene``: covariances,
opacities, cut-offs) and the footprint inputs (largest linear scale per row, the clipped rows' reach box)
do not depend on the camera either. Computing them once per tile instead of once per (tile, view) is what
makes a tiled render cost about what the monolithic one does. ``memo_nbytes`` is what the memo adds, so a
TileCache budget still bounds memory.

``footprint_fast`` is the numba form of ``tile_render.splat_footprint`` (the reference; a test compares
them): one pass over the rows, no temporaries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from qg_dist.cameras.model import Camera
from qg_dist.render.project import Z_NEAR
from qg_dist.scene.model import GaussianScene

PREPARED_BYTES_PER_ROW = 72  # qg_dist.render.cpu.PreparedScene


@njit(cache=True)
def _footprint(pos, smax, cam, k3, margin):
    """(umin, vmin, umax, vmax, hit) of the per-Gaussian boxes (centre +- 3 j s / z + margin) meeting the
    image; cam = R (9), t (3), fx, fy, ppx, ppy, W, H."""
    umin = vmin = np.inf
    umax = vmax = -np.inf
    hit = False
    W, H = cam[16], cam[17]
    for i in range(pos.shape[0]):
        px, py, pz = np.float64(pos[i, 0]), np.float64(pos[i, 1]), np.float64(pos[i, 2])
        z = cam[6] * px + cam[7] * py + cam[8] * pz + cam[11]
        if not (z > Z_NEAR):
            continue
        x = cam[0] * px + cam[1] * py + cam[2] * pz + cam[9]
        y = cam[3] * px + cam[4] * py + cam[5] * pz + cam[10]
        r = k3 * smax[i] / z + margin
        u = cam[12] * x / z + cam[14] - 0.5
        v = cam[13] * y / z + cam[15] - 0.5
        if u + r >= 0 and u - r <= W - 1 and v + r >= 0 and v - r <= H - 1:
            hit = True
            umin = min(umin, u - r)
            vmin = min(vmin, v - r)
            umax = max(umax, u + r)
            vmax = max(vmax, v + r)
    return umin, vmin, umax, vmax, hit


def footprint_fast(positions: np.ndarray, max_scale: np.ndarray, cam: Camera):
    """``splat_footprint(positions, log(max_scale) per row, cam)``: rows [n, 3], largest linear scale [n]."""
    from qg_dist.tiles.tile_render import FOOTPRINT_MARGIN, _clip_rect, jacobian_bound

    if len(positions) == 0:
        return None
    camv = np.concatenate([np.asarray(cam.R, np.float64).reshape(9), np.asarray(cam.t, np.float64),
                           [cam.fx, cam.fy, cam.ppx, cam.ppy, float(cam.width), float(cam.height)]])
    u0, v0, u1, v1, hit = _footprint(np.ascontiguousarray(positions), np.ascontiguousarray(max_scale, np.float64),
                                     camv, 3.0 * jacobian_bound(cam), FOOTPRINT_MARGIN)
    return _clip_rect(u0, v0, u1, v1, cam) if hit else None


@dataclass
class DrawnTile:
    scene: GaussianScene  # the rows drawn: own and ghosts, in source-id order
    ids: np.ndarray  # [m] int64 source ids
    clip: np.ndarray  # [m] bool: contributes only inside the tile's cell
    order: np.ndarray | None  # [m] rows of (own, then ghosts) in drawn order; None when drawn = own rows
    max_scale: np.ndarray  # [m] float64 largest linear scale per row
    reach: tuple[np.ndarray, np.ndarray] | None  # the clipped rows' reach within the cell (lo, hi), or None
    # (free positions, free scales, clipped positions, clipped scales) when any row is clipped, else None
    split: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
    _prepared: object = None

    @property
    def prepared(self):
        """The numba rasterizer's PreparedScene of the drawn rows (made on first use)."""
        if self._prepared is None:
            from qg_dist.render.cpu import PreparedScene

            self._prepared = PreparedScene(self.scene)
        return self._prepared

    def footprint(self, cam: Camera):
        from qg_dist.tiles.tile_render import box_footprint, intersect_rect, union_rect_opt

        if self.split is None:
            return footprint_fast(self.scene.positions, self.max_scale, cam)
        fpos, fs, cpos, cs = self.split
        own = footprint_fast(fpos, fs, cam) if len(fpos) else None
        clipped = None
        if self.reach is not None:
            clipped = intersect_rect(footprint_fast(cpos, cs, cam), box_footprint(self.reach[0], self.reach[1], cam))
        return union_rect_opt(own, clipped)


def _make(tile) -> DrawnTile:
    from qg_dist.store.tile import ghost_radius

    if not tile.has_ghost_info or (len(tile.ghosts) == 0 and not tile.shared.any()):
        scene, ids, clip, order = tile.scene, tile.source_index, np.zeros(len(tile), bool), None
    else:
        both = GaussianScene.concatenate([tile.scene, tile.ghosts]) if len(tile.ghosts) else tile.scene
        raw = np.concatenate([tile.source_index, tile.ghost_index])
        order = np.argsort(raw, kind="stable")  # the single pass breaks depth ties by input index
        scene, ids = both.subset(order), raw[order]
        clip = np.concatenate([tile.shared, np.ones(len(tile.ghosts), bool)])[order]
    max_scale = np.exp(np.asarray(scene.scales, np.float64).max(axis=1)) if len(scene) else np.zeros(0)
    reach = split = None
    if clip.any():
        p = np.asarray(scene.positions[clip], np.float64)
        rad = ghost_radius(scene.scales[clip])[:, None]
        lo = np.maximum((p - rad).min(axis=0), tile.clip_lo)
        hi = np.minimum((p + rad).max(axis=0), tile.clip_hi)
        reach = None if np.any(lo > hi) else (lo, hi)
        free = ~clip
        split = (np.ascontiguousarray(scene.positions[free]), np.ascontiguousarray(max_scale[free]),
                 np.ascontiguousarray(scene.positions[clip]), np.ascontiguousarray(max_scale[clip]))
    return DrawnTile(scene, ids, clip, order, max_scale, reach, split)


def drawn_tile(tile) -> DrawnTile:
    d = tile.__dict__.get("_drawn")
    if d is None:
        d = tile.__dict__["_drawn"] = _make(tile)
    return d


def memo_nbytes(tile) -> int:
    """Bytes the memo adds to a loaded tile (an estimate made before it exists, for cache budgets): the
    drawn copy when the tile has ghosts, the activations, the per-row scale and order."""
    n = len(tile) + (0 if tile.ghosts is None else len(tile.ghosts))
    copy = 0
    if tile.has_ghost_info and (len(tile.ghosts) or tile.shared.any()):
        sc = tile.scene
        copy = sum(a.nbytes for a in (sc.positions, sc.scales, sc.quats, sc.opacity, sc.sh)) // max(len(sc), 1) + 24
    return n * (PREPARED_BYTES_PER_ROW + 8 + 20 + copy)  # + the footprint split (positions, scale)


__all__ = ["DrawnTile", "drawn_tile", "footprint_fast", "memo_nbytes"]
