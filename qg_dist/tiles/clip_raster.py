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
rasterizer's loop plus the clip test); ``render_partial_clipped`` is the numba CPU rasterizer
(:mod:`qg_dist.render.cpu`) with the same per-pixel clip test in its blend, same answer up to rounding,
and as fast as an unclipped render. Both follow the conventions of :mod:`qg_dist.render.reference`.

Notes: memory and time those of the CPU rasterizer. CPU only; the torch backend could take the same
``clip`` option (a box and a flag per Gaussian).
"""

from __future__ import annotations

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.render.project import ALPHA_MAX, ALPHA_MIN, T_MIN, project
from qg_dist.render.reference import depth_order
from qg_dist.render.types import RenderPartial
from qg_dist.scene.model import GaussianScene



def _pixel_to_world(cam: Camera):
    """(A, B, C0, D) with world X(i, j, z) = z * (C0 + i A + j B) + D for the point at view depth z on pixel
    (i, j)'s ray (pixel centre i + 0.5, j + 0.5), and D = -R^T t."""
    from qg_dist.render.cpu import pixel_ray_geometry

    return tuple(pixel_ray_geometry(cam))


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


def render_partial_clipped(
    scene: GaussianScene, cam: Camera, *, clip: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray,
    features: np.ndarray | None = None, ids: np.ndarray | None = None,
) -> RenderPartial:
    """``render_partial_clipped_reference``, fast: the numba CPU rasterizer (qg_dist.render.cpu) with its
    per-pixel clip test on. ``scene`` may be a ``PreparedScene`` (activations reused across views)."""
    from qg_dist.render.cpu import render_partial_cpu

    return render_partial_cpu(scene, cam, features=features, ids=ids, clip=np.asarray(clip, bool),
                              box_lo=box_lo, box_hi=box_hi)


__all__ = ["render_partial_clipped", "render_partial_clipped_reference"]
