"""The reference rasterizer: slow, float64, obviously right. Ground truth for the fast backends' tests.

It follows the forward pass of graphdeco-inria/diff-gaussian-rasterization (``renderCUDA``) pixel by pixel,
with the splat support defined in :mod:`qg_dist.render.project`. For every pixel, Gaussians are visited in
increasing view depth (ties: lower input index first), and for each one:

    d = (i + 0.5 - u, j + 0.5 - v);  skip unless |d_x| <= radius and |d_y| <= radius
    power = -0.5 * (c_xx d_x^2 + c_yy d_y^2) - c_xy d_x d_y;  skip if power > 0
    alpha = min(0.99, opacity * exp(power));  skip if alpha < 1/255
    test_T = T * (1 - alpha);  if test_T < 1e-4: the pixel is done (this Gaussian is not blended)
    w = alpha * T;  colour += w * rgb;  depth += w * z;  feature += w * f;  T = test_T
    the max-weight map keeps the first Gaussian with the largest w (strictly larger replaces).

``clip`` (sort-last rendering of kd cells, :mod:`qg_dist.sortlast`): a Gaussian g with ``clip[g]`` contributes
at pixel p only when the point at its view depth z_g on p's ray lies in the half-open box [box_lo, box_hi)
(world, +-inf allowed); the fast backend's clip test is checked against this one.

Meant for at most a few thousand Gaussians on images of at most ~64x64: the loop runs over Gaussians in
depth order and is vectorised over the pixels of one Gaussian's box, so each pixel sees exactly the
sequence above. :func:`pixel_contributions` is the same recurrence written for a single pixel.
"""

from __future__ import annotations

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.render.project import ALPHA_MAX, ALPHA_MIN, T_MIN, Splats, project
from qg_dist.render.types import RenderPartial
from qg_dist.scene.model import GaussianScene


def depth_order(splats: Splats) -> np.ndarray:  # [M] indices of valid splats, increasing z, ties by index
    idx = np.flatnonzero(splats.valid)
    return idx[np.lexsort((idx, splats.depth[idx]))]


def render_partial_reference(
    scene: GaussianScene,
    cam: Camera,
    *,
    features: np.ndarray | None = None,  # [N, F]
    ids: np.ndarray | None = None,  # [N] int64
    clip: np.ndarray | None = None,  # [N] bool: contribute only inside [box_lo, box_hi)
    box_lo: np.ndarray | None = None,  # [3] world, -inf allowed
    box_hi: np.ndarray | None = None,  # [3] world, +inf allowed
) -> RenderPartial:
    return _render(scene, cam, features, ids, clip, box_lo, box_hi)[0]


def gaussian_weight_sums_reference(scene: GaussianScene, cam: Camera) -> np.ndarray:
    """[N] float64: each Gaussian's blend weight w summed over all pixels of the view."""
    return _render(scene, cam, None, None)[1]


def pixel_ray_geometry(cam: Camera) -> np.ndarray:
    """[4, 3] (A, B, C0, D): the world point at view depth z on pixel (i, j)'s ray (through the pixel centre
    i + 0.5, j + 0.5) is z (C0 + i A + j B) + D, with D = -R^T t the camera centre."""
    Rt = np.asarray(cam.R, np.float64).T
    a = Rt[:, 0] / cam.fx
    b = Rt[:, 1] / cam.fy
    c0 = Rt @ np.array([(0.5 - cam.ppx) / cam.fx, (0.5 - cam.ppy) / cam.fy, 1.0])
    return np.stack([a, b, c0, -Rt @ np.asarray(cam.t, np.float64)])


def _render(scene, cam, features, ids, clip=None, box_lo=None, box_hi=None):
    n = len(scene)
    H, W = cam.height, cam.width
    ids = np.arange(n, dtype=np.int64) if ids is None else np.asarray(ids, np.int64)
    feats = None if features is None else np.asarray(features, np.float64)  # [N, F]
    F = 0 if feats is None else feats.shape[1]

    T = np.ones((H, W))
    color = np.zeros((H, W, 3))
    depth = np.zeros((H, W))
    feat = np.zeros((H, W, F))
    max_w = np.zeros((H, W))
    max_i = np.full((H, W), -1, np.int64)
    done = np.zeros((H, W), bool)
    wsum = np.zeros(n)
    if n == 0:
        return _partial(color, T, depth, max_w, max_i, feat if feats is not None else None), wsum

    sp = project(scene, cam)
    if clip is not None:
        a, b, c0, d = pixel_ray_geometry(cam)
        lo, hi = np.asarray(box_lo, np.float64), np.asarray(box_hi, np.float64)
    for g in depth_order(sp):
        u, v = sp.means2d[g]
        r = sp.radius[g]
        # pixels with |i + 0.5 - u| <= r
        x0, x1 = max(0, int(np.ceil(u - r - 0.5))), min(W - 1, int(np.floor(u + r - 0.5)))
        y0, y1 = max(0, int(np.ceil(v - r - 0.5))), min(H - 1, int(np.floor(v + r - 0.5)))
        if x0 > x1 or y0 > y1:
            continue
        dx = (np.arange(x0, x1 + 1) + 0.5 - u)[None, :]
        dy = (np.arange(y0, y1 + 1) + 0.5 - v)[:, None]
        cxx, cxy, cyy = sp.conic[g]
        power = -0.5 * (cxx * dx * dx + cyy * dy * dy) - cxy * dx * dy
        alpha = np.minimum(ALPHA_MAX, sp.opacity[g] * np.exp(power))
        win = np.s_[y0 : y1 + 1, x0 : x1 + 1]
        Tw = T[win]
        live = ~done[win] & (power <= 0.0) & (alpha >= ALPHA_MIN)
        if clip is not None and clip[g]:
            ii, jj = np.arange(x0, x1 + 1)[None, :, None], np.arange(y0, y1 + 1)[:, None, None]
            X = sp.depth[g] * (c0 + ii * a + jj * b) + d  # [h, w, 3] the point at depth z_g on each ray
            live &= np.all((X >= lo) & (X < hi), axis=-1)
        test_T = Tw * (1.0 - alpha)
        stop = live & (test_T < T_MIN)
        done[win] |= stop
        blend = live & ~stop
        w = np.where(blend, alpha * Tw, 0.0)
        wsum[g] = w.sum()
        color[win] += w[..., None] * sp.rgb[g]
        depth[win] += w * sp.depth[g]
        if F:
            feat[win] += w[..., None] * feats[g]
        better = blend & (w > max_w[win])
        max_w[win] = np.where(better, w, max_w[win])
        max_i[win] = np.where(better, ids[g], max_i[win])
        T[win] = np.where(blend, test_T, Tw)
    return _partial(color, T, depth, max_w, max_i, feat if feats is not None else None), wsum


def pixel_contributions(scene: GaussianScene, cam: Camera, i: int, j: int) -> list[tuple[int, float]]:
    """(input index, blend weight w) of every Gaussian blended at pixel column i, row j, front to back."""
    sp = project(scene, cam)
    T = 1.0
    out = []
    for g in depth_order(sp):
        dx = i + 0.5 - sp.means2d[g, 0]
        dy = j + 0.5 - sp.means2d[g, 1]
        if abs(dx) > sp.radius[g] or abs(dy) > sp.radius[g]:
            continue
        cxx, cxy, cyy = sp.conic[g]
        power = -0.5 * (cxx * dx * dx + cyy * dy * dy) - cxy * dx * dy
        if power > 0.0:
            continue
        alpha = min(ALPHA_MAX, sp.opacity[g] * np.exp(power))
        if alpha < ALPHA_MIN:
            continue
        test_T = T * (1.0 - alpha)
        if test_T < T_MIN:
            break
        out.append((int(g), float(alpha * T)))
        T = test_T
    return out


def _partial(color, T, depth, max_w, max_i, feat) -> RenderPartial:
    return RenderPartial(
        color=color.astype(np.float32),
        transmittance=T.astype(np.float32),
        depth=depth.astype(np.float32),
        max_weight=max_w.astype(np.float32),
        max_id=max_i,
        feature=None if feat is None else feat.astype(np.float32),
    )
