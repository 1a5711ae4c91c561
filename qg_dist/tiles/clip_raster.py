"""Rasterization clipped to a kd cell: the exact sort-last rule for Gaussians that straddle cell walls.

A single-pass render blends, at pixel p, the Gaussians in increasing centre depth z_g. Let X_g(p) be the
point on p's ray at view depth z_g. Along a ray from the camera the cells come in the kd front-to-back
order, and X_g(p) moves away from the camera as z_g grows, so if every Gaussian contributes at p *only in
the cell that contains X_g(p)*, each cell's partial holds a contiguous, depth-ordered run of p's sequence
and the front-to-back fold of the partials is the single-pass render (up to the 1e-4 transmittance stop).

Tiles therefore render their own Gaussians plus *ghost* copies of the neighbours' straddlers (RetinaGS-
style assignment to every cell a splat can reach), and every Gaussian that exists in more than one tile
(``clip`` flag) contributes at pixel p only when X_g(p) lies in the tile's cell; unflagged Gaussians are
drawn as usual. The cell is half-open like kd routing (lo <= x < hi), with +-inf on faces that are not
walls (the outside of the root box), so the cells of all tiles partition space.

``render_partial_clipped_reference`` is the obviously-right float64 numpy version (the reference
rasterizer's loop plus the clip test); ``render_partial_clipped`` is the numba one (projection and depth
order from :mod:`qg_dist.render.project`, 16x16 pixel tiles blended in parallel), same answer up to
rounding. Both follow the conventions of :mod:`qg_dist.render.reference` exactly.

Notes: memory O(n + pairs + H W (6 + F)); time O(n log n + evaluated pixels). CPU only; the renderer's
other backends could take the same ``clip`` option (a box and a flag per Gaussian).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from qg_dist.cameras.model import Camera
from qg_dist.render.project import ALPHA_MAX, ALPHA_MIN, T_MIN, project
from qg_dist.render.reference import depth_order
from qg_dist.render.types import RenderPartial
from qg_dist.scene.model import GaussianScene

TILE = 16


def _pixel_to_world(cam: Camera):
    """(A, B, C0) with world X(i, j, z) = z * (C0 + i A + j B) + D for the point at view depth z on pixel
    (i, j)'s ray (pixel centre i + 0.5, j + 0.5), and D = -R^T t."""
    Rt = np.asarray(cam.R, np.float64).T
    a = Rt[:, 0] / cam.fx
    b = Rt[:, 1] / cam.fy
    c0 = Rt @ np.array([(0.5 - cam.ppx) / cam.fx, (0.5 - cam.ppy) / cam.fy, 1.0])
    d = -Rt @ np.asarray(cam.t, np.float64)
    return a, b, c0, d


def render_partial_clipped_reference(
    scene: GaussianScene, cam: Camera, *, clip: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray,
    features: np.ndarray | None = None, ids: np.ndarray | None = None,
) -> RenderPartial:
    """The reference rasterizer, where Gaussian g with ``clip[g]`` contributes at pixel p only if the
    point at depth z_g on p's ray lies in [box_lo, box_hi) (world, +-inf allowed)."""
    n = len(scene)
    H, W = cam.height, cam.width
    ids = np.arange(n, dtype=np.int64) if ids is None else np.asarray(ids, np.int64)
    feats = None if features is None else np.asarray(features, np.float64).reshape(n, -1)
    F = 0 if feats is None else feats.shape[1]
    T = np.ones((H, W))
    color = np.zeros((H, W, 3))
    depth = np.zeros((H, W))
    feat = np.zeros((H, W, F))
    max_w = np.zeros((H, W))
    max_i = np.full((H, W), -1, np.int64)
    done = np.zeros((H, W), bool)
    a, b, c0, d = _pixel_to_world(cam)
    lo, hi = np.asarray(box_lo, np.float64), np.asarray(box_hi, np.float64)
    if n:
        sp = project(scene, cam)
        for g in depth_order(sp):
            u, v = sp.means2d[g]
            r = sp.radius[g]
            x0, x1 = max(0, int(np.ceil(u - r - 0.5))), min(W - 1, int(np.floor(u + r - 0.5)))
            y0, y1 = max(0, int(np.ceil(v - r - 0.5))), min(H - 1, int(np.floor(v + r - 0.5)))
            if x0 > x1 or y0 > y1:
                continue
            ii = np.arange(x0, x1 + 1)[None, :]
            jj = np.arange(y0, y1 + 1)[:, None]
            dx = ii + 0.5 - u
            dy = jj + 0.5 - v
            cxx, cxy, cyy = sp.conic[g]
            power = -0.5 * (cxx * dx * dx + cyy * dy * dy) - cxy * dx * dy
            alpha = np.minimum(ALPHA_MAX, sp.opacity[g] * np.exp(power))
            win = np.s_[y0: y1 + 1, x0: x1 + 1]
            Tw = T[win]
            live = ~done[win] & (power <= 0.0) & (alpha >= ALPHA_MIN)
            if clip[g]:
                z = sp.depth[g]
                X = z * (c0 + ii[..., None] * a + jj[..., None] * b) + d  # [h, w, 3]
                live &= np.all((X >= lo) & (X < hi), axis=-1)
            test_T = Tw * (1.0 - alpha)
            stop = live & (test_T < T_MIN)
            done[win] |= stop
            blend = live & ~stop
            w = np.where(blend, alpha * Tw, 0.0)
            color[win] += w[..., None] * sp.rgb[g]
            depth[win] += w * sp.depth[g]
            if F:
                feat[win] += w[..., None] * feats[g]
            better = blend & (w > max_w[win])
            max_w[win] = np.where(better, w, max_w[win])
            max_i[win] = np.where(better, ids[g], max_i[win])
            T[win] = np.where(blend, test_T, Tw)
    f32 = np.float32
    return RenderPartial(color.astype(f32), T.astype(f32), depth.astype(f32), max_w.astype(f32), max_i,
                         feat.astype(f32) if feats is not None else None)


@njit(cache=True)
def _bin(x0, x1, y0, y1, ntx, nty):
    """Tile lists (CSR) of the splats in the given (depth) order: splat k covers pixels [x0, x1] x [y0, y1]."""
    m = x0.shape[0]
    ntiles = ntx * nty
    counts = np.zeros(ntiles + 1, np.int64)
    for k in range(m):
        if x0[k] > x1[k]:
            continue
        for ty in range(y0[k] // TILE, y1[k] // TILE + 1):
            for tx in range(x0[k] // TILE, x1[k] // TILE + 1):
                counts[ty * ntx + tx + 1] += 1
    ptr = np.cumsum(counts)
    cur = ptr[:-1].copy()
    lst = np.empty(ptr[-1], np.int32)
    for k in range(m):
        if x0[k] > x1[k]:
            continue
        for ty in range(y0[k] // TILE, y1[k] // TILE + 1):
            for tx in range(x0[k] // TILE, x1[k] // TILE + 1):
                t = ty * ntx + tx
                lst[cur[t]] = k
                cur[t] += 1
    return ptr, lst


@njit(parallel=True, cache=True)
def _blend(ptr, lst, x0, x1, y0, y1, uv, conic, opac, rgb, z, clipf, feat, ids, geo, lo, hi, ntx, W, H,
           out_c, out_t, out_d, out_mw, out_mi, out_f):
    ntiles = ptr.shape[0] - 1
    nf = feat.shape[1]
    for tile in prange(ntiles):
        ty = tile // ntx
        tx = tile - ty * ntx
        bx, by = tx * TILE, ty * TILE
        ex, ey = min(W, bx + TILE), min(H, by + TILE)
        for j in range(by, ey):
            for i in range(bx, ex):
                out_t[j, i] = 1.0
                out_mi[j, i] = -1
        T = np.ones((TILE, TILE))
        col = np.zeros((TILE, TILE, 3))
        dep = np.zeros((TILE, TILE))
        mw = np.zeros((TILE, TILE))
        mi = np.full((TILE, TILE), -1, np.int64)
        fe = np.zeros((TILE, TILE, nf))
        done = np.zeros((TILE, TILE), np.uint8)
        n_live = (ex - bx) * (ey - by)
        for q in range(ptr[tile], ptr[tile + 1]):
            if n_live == 0:
                break
            k = lst[q]
            ia0, ib0 = max(x0[k], bx), min(x1[k], ex - 1)
            ja, jb = max(y0[k], by), min(y1[k], ey - 1)
            cxx, cxy, cyy = conic[k, 0], conic[k, 1], conic[k, 2]
            # alpha >= 1/255 needs power >= -lim: inside the ellipse cxx dx^2 + 2 cxy dx dy + cyy dy^2 <= 2 lim
            lim = np.log(opac[k] * 255.0) + 1e-6
            if lim < 0.0:
                continue
            for j in range(ja, jb + 1):
                dy = j + 0.5 - uv[k, 1]
                disc = cxy * cxy * dy * dy - cxx * (cyy * dy * dy - 2.0 * lim)
                if disc < 0.0:
                    continue
                sq = np.sqrt(disc)
                cx0 = uv[k, 0] - 0.5 + (-cxy * dy - sq) / cxx  # pixel i: dx = i + 0.5 - u
                cx1 = uv[k, 0] - 0.5 + (-cxy * dy + sq) / cxx
                ia = max(ia0, int(np.floor(cx0)) - 1)
                ib = min(ib0, int(np.ceil(cx1)) + 1)
                for i in range(ia, ib + 1):
                    li, lj = i - bx, j - by
                    if done[lj, li]:
                        continue
                    dx = i + 0.5 - uv[k, 0]
                    power = -0.5 * (cxx * dx * dx + cyy * dy * dy) - cxy * dx * dy
                    if power > 0.0 or power < -lim - 1e-3:
                        continue
                    if clipf[k]:
                        inside = True
                        for c in range(3):
                            xc = z[k] * (geo[2, c] + i * geo[0, c] + j * geo[1, c]) + geo[3, c]
                            if not (xc >= lo[c] and xc < hi[c]):
                                inside = False
                        if not inside:
                            continue
                    alpha = min(ALPHA_MAX, opac[k] * np.exp(power))
                    if alpha < ALPHA_MIN:
                        continue
                    t = T[lj, li]
                    test_t = t * (1.0 - alpha)
                    if test_t < T_MIN:
                        done[lj, li] = 1
                        n_live -= 1
                        continue
                    w = alpha * t
                    for c in range(3):
                        col[lj, li, c] += w * rgb[k, c]
                    dep[lj, li] += w * z[k]
                    for f in range(nf):
                        fe[lj, li, f] += w * feat[k, f]
                    if w > mw[lj, li]:
                        mw[lj, li] = w
                        mi[lj, li] = ids[k]
                    T[lj, li] = test_t
        for j in range(by, ey):
            for i in range(bx, ex):
                li, lj = i - bx, j - by
                out_t[j, i] = T[lj, li]
                out_d[j, i] = dep[lj, li]
                out_mw[j, i] = mw[lj, li]
                out_mi[j, i] = mi[lj, li]
                for c in range(3):
                    out_c[j, i, c] = col[lj, li, c]
                for f in range(nf):
                    out_f[j, i, f] = fe[lj, li, f]


def render_partial_clipped(
    scene: GaussianScene, cam: Camera, *, clip: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray,
    features: np.ndarray | None = None, ids: np.ndarray | None = None,
) -> RenderPartial:
    """``render_partial_clipped_reference``, fast (numba)."""
    n = len(scene)
    H, W = cam.height, cam.width
    ids_all = np.arange(n, dtype=np.int64) if ids is None else np.asarray(ids, np.int64)
    nf = 0 if features is None else np.asarray(features).reshape(n, -1).shape[1]
    sp = project(scene, cam) if n else None
    order = depth_order(sp) if n else np.zeros(0, np.int64)
    uv = np.ascontiguousarray(sp.means2d[order]) if n else np.zeros((0, 2))
    r = sp.radius[order] if n else np.zeros(0, np.int64)
    x0 = np.maximum(0, np.ceil(uv[:, 0] - r - 0.5)).astype(np.int64)
    x1 = np.minimum(W - 1, np.floor(uv[:, 0] + r - 0.5)).astype(np.int64)
    y0 = np.maximum(0, np.ceil(uv[:, 1] - r - 0.5)).astype(np.int64)
    y1 = np.minimum(H - 1, np.floor(uv[:, 1] + r - 0.5)).astype(np.int64)
    y1 = np.where(x0 > x1, -1, y1)
    x1 = np.where(y0 > y1, -1, x1)
    ntx, nty = (W + TILE - 1) // TILE, (H + TILE - 1) // TILE
    ptr, lst = _bin(x0, x1, y0, y1, ntx, nty)
    feat = (np.zeros((len(order), 0)) if features is None
            else np.ascontiguousarray(np.asarray(features, np.float64).reshape(n, -1)[order]))
    a, b, c0, d = _pixel_to_world(cam)
    geo = np.stack([a, b, c0, d])
    out_c = np.zeros((H, W, 3))
    out_t = np.ones((H, W))
    out_d = np.zeros((H, W))
    out_mw = np.zeros((H, W))
    out_mi = np.full((H, W), -1, np.int64)
    out_f = np.zeros((H, W, nf))
    if n:
        _blend(ptr, lst, x0, x1, y0, y1, uv, np.ascontiguousarray(sp.conic[order]),
               np.ascontiguousarray(sp.opacity[order]), np.ascontiguousarray(sp.rgb[order]),
               np.ascontiguousarray(sp.depth[order]), np.asarray(clip, np.uint8)[order], feat,
               np.ascontiguousarray(ids_all[order]), geo, np.asarray(box_lo, np.float64),
               np.asarray(box_hi, np.float64), ntx, W, H, out_c, out_t, out_d, out_mw, out_mi, out_f)
    f32 = np.float32
    return RenderPartial(out_c.astype(f32), out_t.astype(f32), out_d.astype(f32), out_mw.astype(f32), out_mi,
                         out_f.astype(f32) if features is not None else None)


__all__ = ["render_partial_clipped", "render_partial_clipped_reference"]
