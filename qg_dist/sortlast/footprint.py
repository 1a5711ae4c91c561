"""Screen footprints: conservative pixel rects of where a tile (or a set of Gaussians) can draw.

They are derived from the renderer's own rules (:mod:`qg_dist.render.project`): a Gaussian is drawn only
with its centre at view depth ``z > 0.2``, and only inside the box ``|i + 0.5 - u| <= radius`` around its
projected centre, where

    radius = ceil(3 sqrt(lambda_1)),  lambda_1 <= |J|^2 s_max^2 + 0.3 + sqrt(0.1)
    |J| <= j / z,  j = sqrt(fx^2 (1 + limx^2) + fy^2 (1 + limy^2))   (Frobenius bound, FOV clamp limx/limy)

so every pixel a Gaussian touches lies within ``3 j s_max / z + 4.5`` pixels of ``(u, v)``.

- ``index_footprint`` works from the index alone (centre box + largest scale of the tile) before the
  tile is loaded: the box is clipped to ``z >= 0.2`` (a box straddling the near plane keeps its front
  part; one wholly behind is skipped) and ``(fx x +- 3 j s) / z`` is extremal at the vertices of the
  clipped box (a linear-fractional function on a polytope), so the rect covers every splat of the tile.
- ``tile_index_footprint`` adds, for a tile that draws Gaussians clipped to its cell (ghosts and shared
  ones, :mod:`qg_dist.sortlast.render`), the rays through its cell within their reach (``box_footprint``).
  ``index_footprints`` is the same for every tile of a store at once (numpy over tiles; a test compares
  it with the per-tile function): what a view's render or the Ray driver uses to skip tiles unread.
- ``splat_footprint`` is the bound per Gaussian once a tile is loaded (tighter): the union of the boxes
  that meet the image; ``footprint_fast`` is its numba form (one pass, no temporaries; tested against it).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from qg_dist.cameras.model import Camera
from qg_dist.render.project import FOV_CLAMP, Z_NEAR
from qg_dist.sortlast.rects import Rect, clip_rect, union_rect
from qg_dist.store.tile import GHOST_SIGMAS

FOOTPRINT_MARGIN = 4.5  # pixels: 3 sqrt(0.3 + sqrt(0.1)) (dilation, eigenvalue floor) + 1 (ceil) + 0.5 slack

_CORNER_BITS = np.array([[(i >> a) & 1 for a in range(3)] for i in range(8)], bool)  # [8, 3]
_EDGES = np.array([(i, i | (1 << a)) for i in range(8) for a in range(3) if not (i >> a) & 1])  # [12, 2]


def jacobian_bound(cam: Camera) -> float:
    """j with |J| <= j / z for the (clamped) projection Jacobian J of any Gaussian."""
    lx, ly = FOV_CLAMP * cam.tan_fovx, FOV_CLAMP * cam.tan_fovy
    return math.sqrt(cam.fx**2 * (1 + lx * lx) + cam.fy**2 * (1 + ly * ly))


def _to_camera(points: np.ndarray, cam: Camera) -> np.ndarray:
    """World points [..., 3] in camera space, written out term by term so that every shape rounds alike."""
    R, t = np.asarray(cam.R, np.float64), np.asarray(cam.t, np.float64)
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    return np.stack([R[r, 0] * x + R[r, 1] * y + R[r, 2] * z + t[r] for r in range(3)], axis=-1)


def _box_vertices_in_front(lo: np.ndarray, hi: np.ndarray, cam: Camera) -> np.ndarray:
    """Camera-space vertices [k, 3] of the box [lo, hi] clipped to z >= Z_NEAR (k = 0: wholly behind)."""
    pc = _to_camera(np.where(_CORNER_BITS, hi, lo), cam)  # [8, 3]
    z = pc[:, 2]
    keep = [pc[z >= Z_NEAR]]
    for i, j in _EDGES:
        zi, zj = z[i] - Z_NEAR, z[j] - Z_NEAR
        if zi * zj < 0:
            keep.append((pc[i] + (zi / (zi - zj)) * (pc[j] - pc[i]))[None])
    v = np.concatenate(keep)
    v[:, 2] = np.maximum(v[:, 2], Z_NEAR)  # rounding of the interpolated points
    return v


def _rect(u0, v0, u1, v1, cam: Camera) -> Rect | None:
    return clip_rect(u0, v0, u1, v1, cam.width, cam.height)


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
    return _rect(u0 - 0.5, v0 - 0.5, u1 - 0.5, v1 - 0.5, cam)


def box_footprint(lo: np.ndarray, hi: np.ndarray, cam: Camera) -> Rect | None:
    """Pixel rect of the rays that pass through the box [lo, hi] at view depth >= 0.2 (world; finite), or
    None: where contributions clipped to that box can land."""
    v = _box_vertices_in_front(np.asarray(lo, np.float64), np.asarray(hi, np.float64), cam)
    if len(v) == 0:
        return None
    u = cam.fx * v[:, 0] / v[:, 2] + cam.ppx
    w = cam.fy * v[:, 1] / v[:, 2] + cam.ppy
    m = 1.0  # rounding of the vertices
    return _rect(float(u.min()) - 0.5 - m, float(w.min()) - 0.5 - m, float(u.max()) - 0.5 + m,
                 float(w.max()) - 0.5 + m, cam)


def tile_index_footprint(index, clip_lo: np.ndarray, clip_hi: np.ndarray, t: int, cam: Camera) -> Rect | None:
    """Conservative rect of everything tile ``t`` draws, from the index alone (None: skip the tile): its own
    Gaussians (centre box, largest scale) and, when it draws clipped ones, the rays through its cell
    (``clip_lo`` / ``clip_hi`` [3], qg_dist.store.tile.clip_boxes) within the reach of what it draws."""
    own = index_footprint(index.centre_lo[t], index.centre_hi[t], index.max_scale[t], cam)
    if index.ghost_count[t] == 0 and own is not None:
        return own
    reach = GHOST_SIGMAS * index.draw_max_scale[t]
    lo = np.maximum(index.draw_lo[t] - reach, clip_lo)
    hi = np.minimum(index.draw_hi[t] + reach, clip_hi)
    if np.any(lo > hi):
        return own
    return union_rect(own, box_footprint(lo, hi, cam))


# -- every tile at once ---------------------------------------------------------------------------------

def _boxes_in_front(lo: np.ndarray, hi: np.ndarray, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(vertices [T, 20, 3], valid [T, 20]) of the boxes [lo, hi] ([T, 3]) clipped to z >= Z_NEAR: the 8
    corners in front, then one point per edge crossing the near plane (``_box_vertices_in_front`` per box)."""
    pc = _to_camera(np.where(_CORNER_BITS[None], hi[:, None, :], lo[:, None, :]), cam)  # [T, 8, 3]
    z = pc[..., 2]
    zi, zj = z[:, _EDGES[:, 0]] - Z_NEAR, z[:, _EDGES[:, 1]] - Z_NEAR  # [T, 12]
    cross = zi * zj < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        f = zi / (zi - zj)
        pi, pj = pc[:, _EDGES[:, 0]], pc[:, _EDGES[:, 1]]
        edge = pi + f[..., None] * (pj - pi)
    v = np.concatenate([pc, edge], axis=1)
    v[..., 2] = np.maximum(v[..., 2], Z_NEAR)
    return v, np.concatenate([z >= Z_NEAR, cross], axis=1)


def _rects(u0, v0, u1, v1, ok, cam: Camera) -> np.ndarray:
    """``clip_rect`` of each row (int64 [T, 4]; rows of -1 where ``ok`` is false or the rect is empty)."""
    out = np.full((len(u0), 4), -1, np.int64)
    for t in np.flatnonzero(ok):
        r = _rect(u0[t], v0[t], u1[t], v1[t], cam)
        if r is not None:
            out[t] = r
    return out


def _extent(vals: np.ndarray, valid: np.ndarray, lowest: bool) -> np.ndarray:
    """Per row, the min (``lowest``) or max of ``vals`` [T, k] over the ``valid`` entries."""
    if lowest:
        return np.where(valid, vals, np.inf).min(axis=1)
    return np.where(valid, vals, -np.inf).max(axis=1)


def index_footprints(index, clip_lo: np.ndarray, clip_hi: np.ndarray, cam: Camera) -> np.ndarray:
    """int64 [T, 4]: ``tile_index_footprint`` of every tile (a row of -1 for None), from the index only.
    ``clip_lo`` / ``clip_hi`` [T, 3]: the tiles' clip boxes (qg_dist.store.tile.clip_boxes)."""
    T = len(index.count)
    if T == 0:
        return np.zeros((0, 4), np.int64)
    v, ok = _boxes_in_front(np.asarray(index.centre_lo, np.float64), np.asarray(index.centre_hi, np.float64), cam)
    k = (3.0 * jacobian_bound(cam) * np.asarray(index.max_scale, np.float64))[:, None]
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    m = FOOTPRINT_MARGIN
    any_v = ok.any(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u0 = _extent((cam.fx * x - k) / z, ok, True) + cam.ppx - m
        u1 = _extent((cam.fx * x + k) / z, ok, False) + cam.ppx + m
        v0 = _extent((cam.fy * y - k) / z, ok, True) + cam.ppy - m
        v1 = _extent((cam.fy * y + k) / z, ok, False) + cam.ppy + m
    own = _rects(u0 - 0.5, v0 - 0.5, u1 - 0.5, v1 - 0.5, any_v, cam)
    has_own = own[:, 0] >= 0
    reach = (GHOST_SIGMAS * np.asarray(index.draw_max_scale, np.float64))[:, None]
    lo = np.maximum(np.asarray(index.draw_lo, np.float64) - reach, clip_lo)
    hi = np.minimum(np.asarray(index.draw_hi, np.float64) + reach, clip_hi)
    need = ((np.asarray(index.ghost_count) > 0) | ~has_own) & ~np.any(lo > hi, axis=1)
    out = own.copy()
    for t in np.flatnonzero(need):  # tiles drawing clipped Gaussians: few per view, per-tile box rects
        r = union_rect(tuple(own[t]) if has_own[t] else None, box_footprint(lo[t], hi[t], cam))
        out[t] = r if r is not None else (-1, -1, -1, -1)
    return out


# -- per Gaussian, once a tile is loaded ----------------------------------------------------------------

def splat_boxes(positions: np.ndarray, log_scales: np.ndarray, cam: Camera):
    """(hit [n] bool, u, v, r [n]): each Gaussian's box (centre +- 3 j s_max / z + margin, in front of the
    near plane) and whether it meets the image, in plain numpy (the reference of ``splat_box``)."""
    p = np.asarray(positions, np.float64) @ np.asarray(cam.R, np.float64).T + np.asarray(cam.t, np.float64)
    z = p[:, 2]
    front = z > Z_NEAR
    with np.errstate(divide="ignore", invalid="ignore"):
        r = 3.0 * jacobian_bound(cam) * np.exp(np.asarray(log_scales, np.float64).max(axis=1)) / z
        r += FOOTPRINT_MARGIN
        u = cam.fx * p[:, 0] / z + cam.ppx - 0.5  # pixel i is hit only if |i - (u - 0.5)| <= radius
        v = cam.fy * p[:, 1] / z + cam.ppy - 0.5
        hit = front & (u + r >= 0) & (u - r <= cam.width - 1) & (v + r >= 0) & (v - r <= cam.height - 1)
    return hit, u, v, r


def splat_footprint(positions: np.ndarray, log_scales: np.ndarray, cam: Camera) -> Rect | None:
    """Conservative pixel rect of the Gaussians ``positions`` [n, 3] / ``log_scales`` [n, 3] (union of the
    per-Gaussian boxes that meet the image), or None when none can reach it."""
    if len(positions) == 0:
        return None
    hit, u, v, r = splat_boxes(positions, log_scales, cam)
    if not hit.any():
        return None
    u, v, r = u[hit], v[hit], r[hit]
    return _rect(float(np.min(u - r)), float(np.min(v - r)), float(np.max(u + r)), float(np.max(v + r)), cam)


@njit(cache=True, inline="always")
def splat_box(pos, i, smax_i, cam, k3, margin):
    """(meets the image, u, v, r) of row ``i``'s box, centre (u, v) +- r = 3 j s / z + margin, at depth
    z > Z_NEAR; cam = R (9), t (3), fx, fy, ppx, ppy, W, H. The one per-Gaussian bound of every kernel here
    and of qg_dist.sortlast.cull."""
    px, py, pz = np.float64(pos[i, 0]), np.float64(pos[i, 1]), np.float64(pos[i, 2])
    z = cam[6] * px + cam[7] * py + cam[8] * pz + cam[11]
    if not (z > Z_NEAR):
        return False, 0.0, 0.0, 0.0
    x = cam[0] * px + cam[1] * py + cam[2] * pz + cam[9]
    y = cam[3] * px + cam[4] * py + cam[5] * pz + cam[10]
    r = k3 * smax_i / z + margin
    u = cam[12] * x / z + cam[14] - 0.5
    v = cam[13] * y / z + cam[15] - 0.5
    return (u + r >= 0 and u - r <= cam[16] - 1 and v + r >= 0 and v - r <= cam[17] - 1), u, v, r


def camera_vector(cam: Camera) -> np.ndarray:
    """What ``splat_box`` takes for a camera: R (9), t (3), fx, fy, ppx, ppy, W, H as float64."""
    return np.concatenate([np.asarray(cam.R, np.float64).reshape(9), np.asarray(cam.t, np.float64),
                           [cam.fx, cam.fy, cam.ppx, cam.ppy, float(cam.width), float(cam.height)]])


@njit(cache=True)
def _footprint(pos, smax, cam, k3, margin):
    """(umin, vmin, umax, vmax, hit) of the per-Gaussian boxes (``splat_box``) meeting the image."""
    umin = vmin = np.inf
    umax = vmax = -np.inf
    hit = False
    for i in range(pos.shape[0]):
        meets, u, v, r = splat_box(pos, i, smax[i], cam, k3, margin)
        if meets:
            hit = True
            umin = min(umin, u - r)
            vmin = min(vmin, v - r)
            umax = max(umax, u + r)
            vmax = max(vmax, v + r)
    return umin, vmin, umax, vmax, hit


def footprint_fast(positions: np.ndarray, max_scale: np.ndarray, cam: Camera) -> Rect | None:
    """``splat_footprint(positions, log(max_scale) per row, cam)``: rows [n, 3], largest linear scale [n]."""
    if len(positions) == 0:
        return None
    u0, v0, u1, v1, hit = _footprint(np.ascontiguousarray(positions), np.ascontiguousarray(max_scale, np.float64),
                                     camera_vector(cam), 3.0 * jacobian_bound(cam), FOOTPRINT_MARGIN)
    return _rect(u0, v0, u1, v1, cam) if hit else None


# -- a set of instances, from their bounds ----------------------------------------------------------------

def labels_footprint(bounds, labels, cam: Camera) -> Rect | None:
    """Conservative pixel rect of every Gaussian carrying one of ``labels`` (``index_footprint`` of each
    instance's centre box and largest scale, qg_dist.scene.label_bounds.LabelBounds), or None when none of
    them can reach the image: outside it, the instances draw nothing."""
    lo, hi, s = bounds.select(labels)
    out = None
    for k in range(len(s)):
        out = union_rect(out, index_footprint(lo[k], hi[k], s[k], cam))
    return out
