"""Render one tile's partial over its screen footprint, with global ids; render a tiled scene.

Footprints are conservative bounds of where the renderer can put any of a tile's splats, derived from
its own rules (:mod:`qg_dist.render.project`): a Gaussian is drawn only with its centre at view depth
``z > 0.2``, and only inside the box ``|i + 0.5 - u| <= radius`` around its projected centre, where

    radius = ceil(3 sqrt(lambda_1)),  lambda_1 <= |J|^2 s_max^2 + 0.3 + sqrt(0.1)
    |J| <= j / z,  j = sqrt(fx^2 (1 + limx^2) + fy^2 (1 + limy^2))   (Frobenius bound, FOV clamp limx/limy)

so every pixel a Gaussian touches lies within ``3 j s_max / z + 4.5`` pixels of ``(u, v)``.

- ``index_footprint`` works from the index alone (centre box + largest scale of the tile) before the
  tile is loaded: the box is clipped to ``z >= 0.2`` (a box straddling the near plane keeps its front
  part; one wholly behind is skipped) and ``(fx x +- 3 j s) / z`` is extremal at the vertices of the
  clipped box (a linear-fractional function on a polytope), so the rect covers every splat of the tile.
  Tiles whose rect misses the image are skipped without being read.
- ``splat_footprint`` is the same bound per Gaussian once the tile is loaded (tighter): the union of the
  boxes that meet the image.
- Gaussians drawn *clipped* to the cell (ghosts and shared ones, :mod:`qg_dist.tiles.clip_raster`) land
  only on rays through the cell within their reach: ``box_footprint`` of that box, intersected with their
  splat footprint (``qg_dist.tiles.drawn.DrawnTile.footprint``; from the index: ``tile_index_footprint``).

The tile is then rendered through a *cropped camera*: the same rays (principal point shifted by the
rect's corner) and the full frame's FOV clamp, so each pixel gets exactly the value the full-frame
render of the tile would give it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.render.project import FOV_CLAMP, Z_NEAR
from qg_dist.render.types import RenderPartial
from qg_dist.store.kdtree import KdTree
from qg_dist.store.order import camera_order
from qg_dist.store.tile import Tile, TileIndex
from qg_dist.tiles.composite import FrontToBack, Rect, TilePartial

FOOTPRINT_MARGIN = 4.5  # pixels: 3 sqrt(0.3 + sqrt(0.1)) (dilation, eigenvalue floor) + 1 (ceil) + 0.5 slack


@dataclass(frozen=True)
class CroppedCamera(Camera):
    """A pixel window of a larger camera: same rays, the FOV clamp of the full frame."""

    clamp_tan_x: float = 0.0  # tan(fov_x / 2) of the full frame
    clamp_tan_y: float = 0.0

    @property
    def tan_fovx(self) -> float:
        return self.clamp_tan_x

    @property
    def tan_fovy(self) -> float:
        return self.clamp_tan_y


def crop_camera(cam: Camera, rect: Rect) -> CroppedCamera:
    x0, y0, x1, y1 = rect
    if not (0 <= x0 < x1 <= cam.width and 0 <= y0 < y1 <= cam.height):
        raise ValueError(f"rect {rect} is not a non-empty window of the {cam.width}x{cam.height} image")
    return CroppedCamera(
        cam.name, x1 - x0, y1 - y0, cam.fx, cam.fy, cam.R, cam.t, cam.ppx - x0, cam.ppy - y0, cam.id,
        clamp_tan_x=cam.tan_fovx, clamp_tan_y=cam.tan_fovy,
    )


def jacobian_bound(cam: Camera) -> float:
    """j with |J| <= j / z for the (clamped) projection Jacobian J of any Gaussian."""
    lx, ly = FOV_CLAMP * cam.tan_fovx, FOV_CLAMP * cam.tan_fovy
    return math.sqrt(cam.fx**2 * (1 + lx * lx) + cam.fy**2 * (1 + ly * ly))


def _clip_rect(x0: float, y0: float, x1: float, y1: float, cam: Camera) -> Rect | None:
    """Pixel rect (half-open) holding every pixel i, j with x0 <= i <= x1, y0 <= j <= y1, clipped to the image."""
    x0, x1 = (min(max(float(x), -1.0), cam.width + 1.0) for x in (x0, x1))
    y0, y1 = (min(max(float(y), -1.0), cam.height + 1.0) for y in (y0, y1))
    ix0, iy0 = max(0, math.floor(x0)), max(0, math.floor(y0))
    ix1, iy1 = min(cam.width, math.ceil(x1) + 1), min(cam.height, math.ceil(y1) + 1)
    if ix0 >= ix1 or iy0 >= iy1:
        return None
    return (ix0, iy0, ix1, iy1)


def _box_vertices_in_front(lo: np.ndarray, hi: np.ndarray, cam: Camera) -> np.ndarray:
    """Camera-space vertices [k, 3] of the box [lo, hi] clipped to z >= Z_NEAR (k = 0: wholly behind)."""
    bits = np.array([[(i >> a) & 1 for a in range(3)] for i in range(8)], bool)
    corners = np.where(bits, hi, lo)  # [8, 3] world
    R, t = np.asarray(cam.R, np.float64), np.asarray(cam.t, np.float64)
    pc = corners @ R.T + t
    z = pc[:, 2]
    keep = [pc[z >= Z_NEAR]]
    for i in range(8):
        for a in range(3):
            j = i | (1 << a)
            if j == i:
                continue
            zi, zj = z[i] - Z_NEAR, z[j] - Z_NEAR
            if zi * zj < 0:
                keep.append((pc[i] + (zi / (zi - zj)) * (pc[j] - pc[i]))[None])
    v = np.concatenate(keep)
    v[:, 2] = np.maximum(v[:, 2], Z_NEAR)  # rounding of the interpolated points
    return v


def index_footprint(centre_lo: np.ndarray, centre_hi: np.ndarray, max_scale: float, cam: Camera) -> Rect | None:
    """Conservative pixel rect of a tile from its centre bounds [3], [3] and largest linear scale, or None
    when none of its Gaussians can reach the image (module docstring)."""
    v = _box_vertices_in_front(np.asarray(centre_lo, np.float64), np.asarray(centre_hi, np.float64), cam)
    if len(v) == 0:
        return None
    k = 3.0 * jacobian_bound(cam) * float(max_scale)
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    m = FOOTPRINT_MARGIN
    u0 = float(np.min((cam.fx * x - k) / z)) + cam.ppx - m
    u1 = float(np.max((cam.fx * x + k) / z)) + cam.ppx + m
    v0 = float(np.min((cam.fy * y - k) / z)) + cam.ppy - m
    v1 = float(np.max((cam.fy * y + k) / z)) + cam.ppy + m
    return _clip_rect(u0 - 0.5, v0 - 0.5, u1 - 0.5, v1 - 0.5, cam)


def box_footprint(lo: np.ndarray, hi: np.ndarray, cam: Camera) -> Rect | None:
    """Pixel rect of the rays that pass through the box [lo, hi] at view depth >= 0.2 (world; finite), or
    None: where contributions clipped to that box can land."""
    v = _box_vertices_in_front(np.asarray(lo, np.float64), np.asarray(hi, np.float64), cam)
    if len(v) == 0:
        return None
    u = cam.fx * v[:, 0] / v[:, 2] + cam.ppx
    w = cam.fy * v[:, 1] / v[:, 2] + cam.ppy
    m = 1.0  # rounding of the vertices
    return _clip_rect(float(u.min()) - 0.5 - m, float(w.min()) - 0.5 - m, float(u.max()) - 0.5 + m,
                      float(w.max()) - 0.5 + m, cam)


def union_rect_opt(a: Rect | None, b: Rect | None) -> Rect | None:
    if a is None or b is None:
        return a if b is None else b
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


def splat_footprint(positions: np.ndarray, log_scales: np.ndarray, cam: Camera) -> Rect | None:
    """Conservative pixel rect of the Gaussians ``positions`` [n, 3] / ``log_scales`` [n, 3] (union of the
    per-Gaussian boxes that meet the image), or None when none can reach it."""
    if len(positions) == 0:
        return None
    R, t = np.asarray(cam.R, np.float64), np.asarray(cam.t, np.float64)
    p = np.asarray(positions, np.float64) @ R.T + t
    front = p[:, 2] > Z_NEAR
    if not front.any():
        return None
    p = p[front]
    z = p[:, 2]
    r = 3.0 * jacobian_bound(cam) * np.exp(np.asarray(log_scales, np.float64)[front].max(axis=1)) / z
    r += FOOTPRINT_MARGIN
    u = cam.fx * p[:, 0] / z + cam.ppx - 0.5  # pixel i is hit only if |i - (u - 0.5)| <= radius
    v = cam.fy * p[:, 1] / z + cam.ppy - 0.5
    hit = (u + r >= 0) & (u - r <= cam.width - 1) & (v + r >= 0) & (v - r <= cam.height - 1)
    if not hit.any():
        return None
    u, v, r = u[hit], v[hit], r[hit]
    return _clip_rect(float(np.min(u - r)), float(np.min(v - r)), float(np.max(u + r)), float(np.max(v + r)), cam)


def intersect_rect(a: Rect | None, b: Rect | None) -> Rect | None:
    if a is None or b is None:
        return None
    r = (max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3]))
    return r if r[0] < r[2] and r[1] < r[3] else None


def _render_partial(scene, cam: Camera, *, backend: str, features, ids, device: str | None = None) -> RenderPartial:
    from qg_dist.render.api import render_partial

    return render_partial(scene, cam, backend=backend, features=features, ids=ids, device=device)


def render_tile(tile: Tile, cam: Camera, *, backend: str = "cpu", features: np.ndarray | None = None,
                rect: Rect | None = None, device: str | None = None) -> TilePartial | None:
    """The partial of ``tile`` over its footprint (within ``rect`` when given), max ids = source ids;
    None when nothing of the tile can reach the image.

    A tile with ghost information (``Tile.has_ghost_info``) is drawn exactly (qg_dist.tiles.clip_raster:
    own Gaussians and ghosts, shared ones clipped to the cell; CPU, whatever ``backend``) unless it has
    neither ghosts nor shared Gaussians; otherwise with ``render_partial``. ``features`` [n, F] per own row
    (ghost rows get zeros), or [n + g, F]: own rows then ghost rows (``tile.ghost_index`` order).
    What the tile draws is prepared once per loaded tile (qg_dist.tiles.drawn) and reused by every view."""
    from qg_dist.tiles.drawn import drawn_tile

    d = drawn_tile(tile)
    fp = d.footprint(cam)
    if rect is not None:
        fp = intersect_rect(fp, rect)
    if fp is None:
        return None
    sub = crop_camera(cam, fp)
    if d.clip.any():
        from qg_dist.tiles.clip_raster import render_partial_clipped

        feats = None
        if features is not None:
            f = np.asarray(features, np.float32)
            if f.shape[0] == len(tile) + len(tile.ghosts) and len(tile.ghosts):
                f = f.reshape(f.shape[0], -1)
                f, g = f[:len(tile)], f[len(tile):]
            else:
                f = f.reshape(len(tile), -1)
                g = np.zeros((len(tile.ghosts), f.shape[1]), np.float32)
            feats = np.concatenate([f, g]) if d.order is None else np.concatenate([f, g])[d.order]
        p = render_partial_clipped(d.prepared, sub, clip=d.clip, box_lo=tile.clip_lo, box_hi=tile.clip_hi,
                                   features=feats, ids=d.ids)
    else:
        scene = d.prepared if backend == "cpu" else d.scene
        p = _render_partial(scene, sub, backend=backend, features=features, ids=d.ids, device=device)
    return TilePartial(tile.id, fp, p)


def tile_index_footprint(tree: KdTree, index: TileIndex, t: int, cam: Camera) -> Rect | None:
    """Conservative rect of everything tile ``t`` draws, from the index alone (None: skip the tile): its own
    Gaussians (centre box, largest scale) and, when it draws clipped ones, the rays through its cell within
    the reach of what it draws."""
    own = index_footprint(index.centre_lo[t], index.centre_hi[t], index.max_scale[t], cam)
    if index.ghost_count[t] == 0 and own is not None:
        return own
    from qg_dist.store.tile import GHOST_SIGMAS, clip_box

    clo, chi = clip_box(tree, t)
    reach = GHOST_SIGMAS * index.draw_max_scale[t]
    lo = np.maximum(index.draw_lo[t] - reach, clo)
    hi = np.minimum(index.draw_hi[t] + reach, chi)
    if np.any(lo > hi):
        return own
    return union_rect_opt(own, box_footprint(lo, hi, cam))


def render_tiled(tree: KdTree, index: TileIndex, load: Callable[[int], Tile], cam: Camera, *,
                 backend: str = "cpu", features: Callable[[Tile], np.ndarray] | None = None,
                 order: np.ndarray | None = None, stats: dict | None = None, device: str | None = None
                 ) -> RenderPartial:
    """Render a tiled scene one tile at a time (memory: one tile + one frame), folded front to back.

    ``load(tile_id) -> Tile`` (``TileStore.load_tile``, or a dict's ``__getitem__``); ``order`` overrides
    the kd order (for tests); ``stats`` is filled with tiles rendered / skipped and pixels rendered."""
    order = camera_order(tree, cam) if order is None else np.asarray(order)
    acc = FrontToBack(cam.height, cam.width)
    n_index_skip = n_splat_skip = pixels = 0
    for t in order:
        t = int(t)
        if tile_index_footprint(tree, index, t, cam) is None:
            n_index_skip += 1
            continue
        tile = load(t)
        tp = render_tile(tile, cam, backend=backend, features=None if features is None else features(tile),
                         device=device)
        if tp is None:
            n_splat_skip += 1
            continue
        pixels += (tp.rect[2] - tp.rect[0]) * (tp.rect[3] - tp.rect[1])
        acc.add(tp)
    if stats is not None:
        stats.update(tiles=len(order), rendered=len(order) - n_index_skip - n_splat_skip,
                     skipped_by_index=n_index_skip, skipped_by_splats=n_splat_skip, pixels_rendered=pixels,
                     pixels_per_view=cam.width * cam.height)
    return acc.result()


def render_store(store, cam: Camera, *, backend: str = "cpu",
                 features: Callable[[Tile], np.ndarray] | None = None, stats: dict | None = None,
                 device: str | None = None, cache=None) -> RenderPartial:
    """``render_tiled`` over a :class:`~qg_dist.store.reader.TileStore`, streaming its tiles (through
    ``cache``, a :class:`~qg_dist.tiles.cache.TileCache`, when given)."""
    load = store.load_tile if cache is None else cache.load
    return render_tiled(store.tree, store.index, load, cam, backend=backend, features=features,
                        stats=stats, device=device)
