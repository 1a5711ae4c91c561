"""What a loaded tile draws, prepared once and reused by every view that reaches it.

    d = drawn_tile(tile)           # memoised in tile.drawn: rows, ids, clip flags, CPU activations, footprints
    d.footprint(cam)               # conservative pixel rect of everything the tile can put in the image

The drawn rows (own Gaussians and ghost copies, in source-id order so depth ties break like the single
pass) are a copy of the tile's rows, merged in one pass per column (both runs are sorted by source id:
``_merged``, ~1.6x faster than concatenating then gathering, which ``make_reference`` still does for the
tests); the numba rasterizer's activations (``PreparedScene``: covariances,
opacities, cut-offs) and the footprint inputs (largest linear scale per row, the clipped rows' reach box)
do not depend on the camera either. Computing them once per tile instead of once per (tile, view) is what
makes a tiled render cost about what the monolithic one does. ``memo_nbytes`` is what the memo adds, so a
TileCache budget still bounds memory.

The memo lives in the tile's ``drawn`` field (made on first use by ``drawn_tile``), so it is dropped with
the tile when a cache evicts it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from qg_dist.cameras.model import Camera
from qg_dist.render.cpu import PreparedScene
from qg_dist.scene.model import GaussianScene
from qg_dist.sortlast.footprint import box_footprint, footprint_fast
from qg_dist.sortlast.rects import intersect_rect, union_rect
from qg_dist.store.tile import ghost_radius

# per drawn row: the activations, the order (8) and the footprint split (positions 12 + scale 8)
MEMO_FIXED_BYTES_PER_ROW = PreparedScene.BYTES_PER_ROW + 8 + 20


def memo_bytes_per_row(row_bytes: int, copied: bool) -> int:
    """What the memo adds per drawn row: fixed parts, plus the row's own ``row_bytes`` (and 24 bytes of id,
    flags and order) when the drawn rows are a copy (a tile with ghosts or shared Gaussians)."""
    return MEMO_FIXED_BYTES_PER_ROW + (row_bytes + 24 if copied else 0)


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
            self._prepared = PreparedScene(self.scene)
        return self._prepared

    def footprint(self, cam: Camera):
        if self.split is None:
            return footprint_fast(self.scene.positions, self.max_scale, cam)
        fpos, fs, cpos, cs = self.split
        own = footprint_fast(fpos, fs, cam) if len(fpos) else None
        clipped = None
        if self.reach is not None:
            clipped = intersect_rect(footprint_fast(cpos, cs, cam), box_footprint(self.reach[0], self.reach[1], cam))
        return union_rect(own, clipped)


@njit(cache=True)
def _merge_rows(a, b, from_a, out):
    """``out`` [n + g, w]: row k is the next unused row of ``a`` [n, w] when ``from_a[k]``, else of ``b``."""
    ia = 0
    ib = 0
    w = out.shape[1]
    for k in range(out.shape[0]):
        if from_a[k]:
            for c in range(w):
                out[k, c] = a[ia, c]
            ia += 1
        else:
            for c in range(w):
                out[k, c] = b[ib, c]
            ib += 1


@njit(cache=True)
def _max_log_scale(log_scales, out):
    """out[i] = max_k log_scales[i, k] (float32 [n, 3] -> float64 [n]; numpy's axis-1 max of 3 is ~5x slower)."""
    for i in range(log_scales.shape[0]):
        out[i] = max(log_scales[i, 0], log_scales[i, 1], log_scales[i, 2])


def _merged(tile) -> tuple[GaussianScene, np.ndarray, np.ndarray, np.ndarray]:
    """(rows, ids, clip, order) of own rows and ghosts merged by source id (both runs are sorted and their
    ids disjoint): one pass per column (a numba merge), where a concatenation then a gather copies twice."""
    own, gi = tile.source_index, tile.ghost_index
    n, g = len(own), len(gi)
    from_own = np.zeros(n + g, bool)
    from_own[np.arange(n) + np.searchsorted(gi, own)] = True  # where each own row lands: after smaller ghosts
    order = np.empty(n + g, np.int64)
    order[from_own] = np.arange(n)
    order[~from_own] = n + np.arange(g)

    def col(a, b):  # rows as raw 4-byte words (or bytes): two compiled versions of the merge serve every column
        a, b = np.ascontiguousarray(a), np.ascontiguousarray(b, a.dtype)
        out = np.empty((n + g,) + a.shape[1:], a.dtype)
        w = int(np.prod(a.shape[1:], dtype=np.int64))  # elements per row (reshape cannot infer it for 0 rows)
        word = np.uint32 if a.dtype.itemsize % 4 == 0 else np.uint8
        _merge_rows(a.reshape(n, w).view(word), b.reshape(g, w).view(word), from_own,
                    out.reshape(n + g, w).view(word))
        return out

    sc, gh = tile.scene, tile.ghosts
    sh = gh.sh if gh.sh.shape[1] == sc.sh.shape[1] else GaussianScene.concatenate([sc, gh]).sh[n:]
    scene = GaussianScene(col(sc.positions, gh.positions), col(sc.scales, gh.scales), col(sc.quats, gh.quats),
                          col(sc.opacity[:, None], gh.opacity[:, None])[:, 0], col(sc.sh, sh))
    clip = col(np.asarray(tile.shared, np.uint8)[:, None], np.ones((g, 1), np.uint8))[:, 0].astype(bool)
    ids = col(own[:, None], gi[:, None])[:, 0]
    return scene, ids, clip, order


def _make(tile) -> DrawnTile:
    if not tile.has_ghost_info or (len(tile.ghosts) == 0 and not tile.shared.any()):
        scene, ids, clip, order = tile.scene, tile.source_index, np.zeros(len(tile), bool), None
    else:
        scene, ids, clip, order = _merged(tile)  # the single pass breaks depth ties by input index
    max_scale = np.zeros(len(scene))
    if len(scene):
        _max_log_scale(np.ascontiguousarray(scene.scales, np.float32), max_scale)
        np.exp(max_scale, out=max_scale)
    return _finish(tile, scene, ids, clip, order, max_scale)


def make_reference(tile) -> DrawnTile:
    """``_make`` as first written (concatenate, then a stable argsort and a gather): what tests compare to."""
    if not tile.has_ghost_info or (len(tile.ghosts) == 0 and not tile.shared.any()):
        scene, ids, clip, order = tile.scene, tile.source_index, np.zeros(len(tile), bool), None
    else:
        both = GaussianScene.concatenate([tile.scene, tile.ghosts]) if len(tile.ghosts) else tile.scene
        raw = np.concatenate([tile.source_index, tile.ghost_index])
        order = np.argsort(raw, kind="stable")
        scene, ids = both.subset(order), raw[order]
        clip = np.concatenate([tile.shared, np.ones(len(tile.ghosts), bool)])[order]
    max_scale = np.exp(np.asarray(scene.scales, np.float64).max(axis=1)) if len(scene) else np.zeros(0)
    return _finish(tile, scene, ids, clip, order, max_scale)


def _finish(tile, scene: GaussianScene, ids, clip, order, max_scale) -> DrawnTile:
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
    """What ``tile`` draws (made once, kept in ``tile.drawn``)."""
    if tile.drawn is None:
        tile.drawn = _make(tile)
    return tile.drawn


def memo_nbytes(tile) -> int:
    """Bytes the memo adds to a loaded tile (an estimate made before it exists, for cache budgets): the
    drawn copy when the tile has ghosts, the activations, the per-row scale and order."""
    n = len(tile) + (0 if tile.ghosts is None else len(tile.ghosts))
    copied = bool(tile.has_ghost_info and (len(tile.ghosts) or tile.shared.any()))
    sc = tile.scene
    row = sum(a.nbytes for a in (sc.positions, sc.scales, sc.quats, sc.opacity, sc.sh)) // max(len(sc), 1)
    return n * memo_bytes_per_row(row, copied)


__all__ = ["DrawnTile", "drawn_tile", "make_reference", "memo_bytes_per_row", "memo_nbytes"]
