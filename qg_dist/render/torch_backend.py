"""Torch rasterizer: the reference's semantics, vectorised, binned into 16x16-pixel screen bins and chunked; CPU or CUDA.

1. Projection (float64, ``proj_chunk`` Gaussians at a time): the same splat, rect and support as the
   numba backend (:mod:`qg_dist.render.cpu`), so the two agree up to float32 rounding.
2. Stable depth sort (ties keep input order), then (16x16 bin, splat) pairs from each splat's bin box,
   kept where its alpha >= 1/255 ellipse meets the bin, and a stable sort by bin: every bin list is
   in depth order.
3. Blend, runs of whole bins at a time (at most ``pixel_pairs`` pixel-splat candidates): each pair is
   expanded to (pixel, splat) pairs over its rect and, row by row, its ellipse; a stable sort by pixel
   keeps each pixel's splats in depth order; then the reference's recurrence as segmented scans:
   T before/after each splat from a float64 running sum of log(1 - alpha), the stop rule (the first
   splat taking T below 1e-4 and all after it dropped: T only falls), weights, colour/depth/feature
   sums by index_add, and the first maximum weight by two scatter reductions.

No early termination: hidden splats are evaluated too (the numba backend skips them), so this backend is
for GPUs and for cross-checking. Memory: O(N) per-Gaussian and O(pairs) tensors, plus ~20 temporaries of
``pixel_pairs`` elements; never N x pixels.
"""

from __future__ import annotations

import math

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.render.project import ALPHA_MAX, ALPHA_MIN, DILATION, FOV_CLAMP, T_MIN, Z_NEAR
from qg_dist.render.sh import SH_C0, SH_C1, SH_C2, SH_C3
from qg_dist.render.types import RenderPartial
from qg_dist.scene.model import GaussianScene

try:
    import torch
except ImportError:  # pragma: no cover - exercised only without torch
    torch = None

BIN = 16
_PMIN_MARGIN = 1e-4  # as in the numba backend: the support test is this much more permissive


def _require_torch():
    if torch is None:
        raise ImportError("the 'torch' render backend needs PyTorch: pip install qg-dist[torch]")


def _device(device: str | None):
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} requested but CUDA is not available")
    return dev


def _sh_rgb(sh, dirs):  # sh [n, K, 3], dirs [n, 3] unit -> [n, 3], float64
    K = sh.shape[1]
    x, y, z = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    basis = [torch.full_like(x, SH_C0)]
    if K > 1:
        basis += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if K > 4:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        basis += [SH_C2[0] * xy, SH_C2[1] * yz, SH_C2[2] * (2 * zz - xx - yy), SH_C2[3] * xz, SH_C2[4] * (xx - yy)]
    if K > 9:
        basis += [
            SH_C3[0] * y * (3 * xx - yy),
            SH_C3[1] * xy * z,
            SH_C3[2] * y * (4 * zz - xx - yy),
            SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy),
            SH_C3[4] * x * (4 * zz - xx - yy),
            SH_C3[5] * z * (xx - yy),
            SH_C3[6] * x * (xx - 3 * yy),
        ]
    b = torch.stack(basis, dim=1)  # [n, K]
    return torch.clamp_min(torch.einsum("nk,nkc->nc", b, sh) + 0.5, 0.0)


def _project_chunk(scene: GaussianScene, lo: int, hi: int, cam: Camera, dev):
    f64 = torch.float64
    R = torch.as_tensor(np.asarray(cam.R, np.float64), device=dev)
    t = torch.as_tensor(np.asarray(cam.t, np.float64), device=dev)
    pos = torch.as_tensor(scene.positions[lo:hi], device=dev).to(f64)
    p = pos @ R.T + t
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    front = z > Z_NEAR
    zs = torch.where(front, z, torch.ones_like(z))
    u = cam.fx * x / zs + cam.ppx
    v = cam.fy * y / zs + cam.ppy
    limx, limy = FOV_CLAMP * cam.tan_fovx, FOV_CLAMP * cam.tan_fovy
    tx = torch.clamp(x / zs, -limx, limx) * zs
    ty = torch.clamp(y / zs, -limy, limy) * zs
    j00, j02 = cam.fx / zs, -cam.fx * tx / (zs * zs)
    j11, j12 = cam.fy / zs, -cam.fy * ty / (zs * zs)
    m0 = j00[:, None] * R[0] + j02[:, None] * R[2]  # rows of J @ R
    m1 = j11[:, None] * R[1] + j12[:, None] * R[2]

    q = torch.as_tensor(scene.quats[lo:hi], device=dev).to(f64)
    q = q / torch.linalg.norm(q, dim=1, keepdim=True)
    w_, qx, qy, qz = q.unbind(1)
    rot = torch.stack([
        torch.stack([1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - w_ * qz), 2 * (qx * qz + w_ * qy)], 1),
        torch.stack([2 * (qx * qy + w_ * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - w_ * qx)], 1),
        torch.stack([2 * (qx * qz - w_ * qy), 2 * (qy * qz + w_ * qx), 1 - 2 * (qx * qx + qy * qy)], 1),
    ], 1)
    s2 = torch.exp(2.0 * torch.as_tensor(scene.scales[lo:hi], device=dev).to(f64))
    sigma = torch.einsum("nij,nj,nkj->nik", rot, s2, rot)
    a = torch.einsum("ni,nij,nj->n", m0, sigma, m0) + DILATION
    b = torch.einsum("ni,nij,nj->n", m0, sigma, m1)
    c = torch.einsum("ni,nij,nj->n", m1, sigma, m1) + DILATION
    det = a * c - b * b
    ok_det = det > 0
    dets = torch.where(ok_det, det, torch.ones_like(det))
    ca, cb, cc = c / dets, -b / dets, a / dets
    mid = 0.5 * (a + c)
    lam1 = mid + torch.sqrt(torch.clamp_min(mid * mid - det, 0.1))
    r = torch.ceil(3.0 * torch.sqrt(lam1))
    o = torch.sigmoid(torch.as_tensor(scene.opacity[lo:hi], device=dev).to(f64))
    ok_o = o >= ALPHA_MIN
    pmin = -torch.log(255.0 * torch.where(ok_o, o, torch.ones_like(o))) - _PMIN_MARGIN
    kq = -2.0 * pmin
    ex = torch.minimum(r, torch.sqrt(kq * a) * (1.0 + 1e-4) + 1e-3)
    ey = torch.minimum(r, torch.sqrt(kq * c) * (1.0 + 1e-4) + 1e-3)
    x0 = torch.clamp_min(torch.ceil(u - ex - 0.5), 0.0)
    x1 = torch.clamp_max(torch.floor(u + ex - 0.5), cam.width - 1.0)
    y0 = torch.clamp_min(torch.ceil(v - ey - 0.5), 0.0)
    y1 = torch.clamp_max(torch.floor(v + ey - 0.5), cam.height - 1.0)
    finite = torch.isfinite(ca) & torch.isfinite(cb) & torch.isfinite(cc) & torch.isfinite(u) & torch.isfinite(v)
    valid = front & ok_det & ok_o & finite & (x0 <= x1) & (y0 <= y1)
    idx = torch.nonzero(valid).squeeze(1)

    centre = torch.as_tensor(cam.center, device=dev)
    d = pos[idx] - centre
    d = d / torch.linalg.norm(d, dim=1, keepdim=True)
    sh = torch.as_tensor(scene.sh[lo:hi], device=dev)[idx].to(f64)
    rgb = _sh_rgb(sh, d)
    return dict(
        index=idx + lo, z=z[idx], u=u[idx], v=v[idx], ca=ca[idx], cb=cb[idx], cc=cc[idx], o=o[idx],
        pmin=pmin[idx], rgb=rgb, x0=x0[idx].long(), x1=x1[idx].long(), y0=y0[idx].long(), y1=y1[idx].long(),
    )


def _quad_min_rect(A, B, C, xa, xb, ya, yb):
    """Elementwise min over [xa, xb] x [ya, yb] of A x^2 + 2 B x y + C y^2."""
    inside = (xa <= 0) & (xb >= 0) & (ya <= 0) & (yb >= 0)
    best = torch.full_like(A, math.inf)
    for e in (xa, xb):
        yy = torch.minimum(yb, torch.maximum(ya, -B * e / C))
        best = torch.minimum(best, A * e * e + 2 * B * e * yy + C * yy * yy)
    for f in (ya, yb):
        xx = torch.minimum(xb, torch.maximum(xa, -B * f / A))
        best = torch.minimum(best, A * xx * xx + 2 * B * xx * f + C * f * f)
    return torch.where(inside, torch.zeros_like(best), best)


def _pairs(g, ntx: int, chunk: int):
    """(bin, splat) pairs, splats in depth order; returns bin ids and splat rows, sorted by bin, stably."""
    m = g["z"].shape[0]
    bins, rows = [], []
    for lo in range(0, m, chunk):
        hi = min(m, lo + chunk)
        x0, x1, y0, y1 = g["x0"][lo:hi], g["x1"][lo:hi], g["y0"][lo:hi], g["y1"][lo:hi]
        tx0, ty0 = x0 // BIN, y0 // BIN
        tw, th = x1 // BIN - tx0 + 1, y1 // BIN - ty0 + 1
        nbox = tw * th
        row = torch.repeat_interleave(torch.arange(lo, hi, device=x0.device), nbox)
        first = torch.cumsum(nbox, 0) - nbox
        loc = torch.arange(row.shape[0], device=x0.device) - torch.repeat_interleave(first, nbox)
        r = row - lo
        tx = tx0[r] + loc % tw[r]
        ty = ty0[r] + loc // tw[r]
        # this bin's part of the splat's rect, in offsets from the centre (pixel centres at i + 0.5)
        pxa = torch.maximum(x0[r], tx * BIN).double() + 0.5 - g["u"][row]
        pxb = torch.minimum(x1[r], tx * BIN + BIN - 1).double() + 0.5 - g["u"][row]
        pya = torch.maximum(y0[r], ty * BIN).double() + 0.5 - g["v"][row]
        pyb = torch.minimum(y1[r], ty * BIN + BIN - 1).double() + 0.5 - g["v"][row]
        q = _quad_min_rect(g["ca"][row], g["cb"][row], g["cc"][row], pxa, pxb, pya, pyb)
        kq = -2.0 * g["pmin"][row] * (1.0 + 1e-4) + 1e-4
        hit = (nbox[r] == 1) | (q <= kq)
        bins.append((ty * ntx + tx)[hit])
        rows.append(row[hit])
    bn = torch.cat(bins)
    row = torch.cat(rows)
    order = torch.sort(bn, stable=True).indices
    return bn[order], row[order]


def _blend_pixel_pairs(g, bn, row, t_pair, ntx, W, feat, out):
    """Blend the (bin, splat) pairs ``bin``/``row`` of a run of whole bins: expand them to (pixel, splat)
    pairs over each splat's rect and, per row, its alpha >= 1/255 ellipse; sort by pixel (stably, so
    each pixel's splats stay in depth order); then the reference's recurrence as segmented scans."""
    dev = bn.device
    f64 = torch.float64
    bx, by = (bn % ntx) * BIN, (bn // ntx) * BIN
    xa0 = torch.maximum(g["x0"][row], bx)
    xb0 = torch.minimum(g["x1"][row], bx + BIN - 1)
    ya0 = torch.maximum(g["y0"][row], by)
    yb0 = torch.minimum(g["y1"][row], by + BIN - 1)
    nrows = torch.clamp_min(yb0 - ya0 + 1, 0)
    rp = torch.repeat_interleave(torch.arange(row.numel(), device=dev), nrows)  # (pair, row) -> pair
    first = torch.cumsum(nrows, 0) - nrows
    y = ya0[rp] + torch.arange(rp.numel(), device=dev) - first[rp]
    gr = row[rp]
    u, v = g["u"][gr], g["v"][gr]
    ca, cb, cc = g["ca"][gr], g["cb"][gr], g["cc"][gr]
    dy = y.to(f64) + 0.5 - v
    kq = -2.0 * g["pmin"][gr] * (1.0 + 1e-5) + 1e-5
    disc = (cb * cb - ca * cc) * dy * dy + ca * kq
    sq = torch.sqrt(torch.clamp_min(disc, 0.0))
    xa = torch.maximum(xa0[rp], torch.ceil(u - 0.5 + (-cb * dy - sq) / ca).long())
    xb = torch.minimum(xb0[rp], torch.floor(u - 0.5 + (-cb * dy + sq) / ca).long())
    ncols = torch.where(disc >= 0, torch.clamp_min(xb - xa + 1, 0), torch.zeros_like(xa))
    pp = torch.repeat_interleave(torch.arange(rp.numel(), device=dev), ncols)  # (pixel, splat) -> row pair
    first = torch.cumsum(ncols, 0) - ncols
    x = xa[pp] + torch.arange(pp.numel(), device=dev) - first[pp]
    y = y[pp]
    gs = gr[pp]
    # float64: for long thin splats the quadratic form cancels badly in float32
    dx = x.to(f64) + 0.5 - g["u"][gs]
    dy = dy[pp]
    power = -0.5 * (g["ca"][gs] * dx * dx + g["cc"][gs] * dy * dy) - g["cb"][gs] * dx * dy
    alpha = torch.clamp_max(g["o"][gs] * torch.exp(power), ALPHA_MAX)
    f32 = t_pair
    keep = (power <= 0) & (alpha >= ALPHA_MIN)
    pix = (y * W + x)[keep]
    gs = gs[keep]
    alpha = alpha[keep]
    if pix.numel() == 0:
        return
    order = torch.sort(pix, stable=True).indices  # pixel-major; depth order kept within a pixel
    pix, gs, alpha = pix[order], gs[order], alpha[order]
    # T before / after each pair, per pixel segment, from a float64 running sum of log(1 - alpha)
    lg = torch.log1p(-alpha)
    cs = torch.cumsum(lg, 0)
    new_seg = torch.ones_like(pix, dtype=torch.bool)
    new_seg[1:] = pix[1:] != pix[:-1]
    seg = torch.cumsum(new_seg.long(), 0) - 1
    base = (cs - lg)[new_seg][seg]
    t_after = torch.exp(cs - base)
    t_before = torch.exp(cs - lg - base)
    blend = t_after >= T_MIN  # the first pair below 1e-4 and all later ones (T only falls) are dropped
    w = torch.where(blend, alpha * t_before, torch.zeros_like(t_before)).to(torch.float32)
    logT = out["scratch_logT"]  # [H*W] float64 zeros, kept zero between batches
    logT.index_add_(0, pix, torch.where(blend, lg, torch.zeros_like(lg)))
    touched = torch.unique_consecutive(pix)
    out["T"].view(-1)[touched] = torch.exp(logT[touched]).to(torch.float32)
    logT[touched] = 0.0
    out["color"].view(-1, 3).index_add_(0, pix, w[:, None] * f32["rgb"][gs])
    out["depth"].view(-1).index_add_(0, pix, w * f32["z"][gs])
    if "weight_sums" in out:
        out["weight_sums"].index_add_(0, gs, w.to(f64))
    if feat is not None:
        out["feature"].view(-1, feat.shape[1]).index_add_(0, pix, w[:, None] * feat[gs])
    # max weight, ties to the first in depth order: the max per pixel, then the first pair that reaches it
    mw = out["max_weight"].view(-1)
    mw.scatter_reduce_(0, pix, w, reduce="amax")
    pos = torch.arange(pix.numel(), device=dev)
    win = blend & (w == mw[pix]) & (w > 0)
    big = out["scratch_first"]  # [H*W] int64, kept at its sentinel between batches
    sentinel = big.new_tensor(torch.iinfo(torch.int64).max)
    big.scatter_reduce_(0, pix[win], pos[win], reduce="amin")
    hit = touched[big[touched] < sentinel]
    out["max_row"].view(-1)[hit] = gs[big[hit]]
    big[touched] = sentinel


def render_partial_torch(
    scene: GaussianScene,
    cam: Camera,
    *,
    features: np.ndarray | None = None,  # [N, F]
    ids: np.ndarray | None = None,  # [N] int64
    device: str | None = None,  # "cpu", "cuda"; None: cuda when available
    proj_chunk: int = 1 << 20,  # Gaussians projected at a time
    pair_chunk: int = 1 << 18,  # Gaussians expanded to bin pairs at a time
    pixel_pairs: int = 1 << 22,  # bound on (pixel, splat) pairs blended at a time
) -> RenderPartial:
    return _render(scene, cam, features, ids, device, False, proj_chunk, pair_chunk, pixel_pairs)[0]


def gaussian_weight_sums_torch(scene: GaussianScene, cam: Camera, *, device: str | None = None) -> np.ndarray:
    """[N] float64: each Gaussian's blend weight w summed over all pixels of the view."""
    return _render(scene, cam, None, None, device, True, 1 << 20, 1 << 18, 1 << 22)[1]


def _render(scene, cam, features, ids, device, want_weights, proj_chunk, pair_chunk, pixel_pairs):
    _require_torch()
    dev = _device(device)
    n = len(scene)
    H, W = cam.height, cam.width
    ntx = (W + BIN - 1) // BIN
    nf = 0 if features is None else np.asarray(features).shape[1]

    f32 = torch.float32
    out = dict(
        T=torch.ones(H, W, dtype=f32, device=dev),
        color=torch.zeros(H, W, 3, dtype=f32, device=dev),
        depth=torch.zeros(H, W, dtype=f32, device=dev),
        max_weight=torch.zeros(H, W, dtype=f32, device=dev),
        max_row=torch.full((H, W), -1, dtype=torch.int64, device=dev),
        feature=torch.zeros(H, W, nf, dtype=f32, device=dev),
        scratch_logT=torch.zeros(H * W, dtype=torch.float64, device=dev),
        scratch_first=torch.full((H * W,), torch.iinfo(torch.int64).max, dtype=torch.int64, device=dev),
    )
    parts = [_project_chunk(scene, lo, min(n, lo + proj_chunk), cam, dev) for lo in range(0, n, proj_chunk)]
    m = sum(p["z"].shape[0] for p in parts)
    if m:
        g = {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
        order = torch.sort(g["z"], stable=True).indices  # g["index"] ascending, so ties keep input order
        g = {k: val[order] for k, val in g.items()}
        bin_of_pair, row_of_pair = _pairs(g, ntx, pair_chunk)
        t_pair = {k: g[k].to(f32) for k in ("z", "rgb")}
        if want_weights:
            out["weight_sums"] = torch.zeros(m, dtype=torch.float64, device=dev)
        feat = None
        if nf:
            feat = torch.as_tensor(np.asarray(features, np.float32), device=dev)[g["index"]]
        # runs of whole bins whose (bounding) pixel-pair count stays within the budget
        x0, x1, y0, y1 = (g[k][row_of_pair] for k in ("x0", "x1", "y0", "y1"))
        bx, by = (bin_of_pair % ntx) * BIN, (bin_of_pair // ntx) * BIN
        area = ((torch.minimum(x1, bx + BIN - 1) - torch.maximum(x0, bx) + 1)
                * (torch.minimum(y1, by + BIN - 1) - torch.maximum(y0, by) + 1))
        csum = torch.cumsum(area, 0)
        last_of_bin = torch.ones_like(bin_of_pair, dtype=torch.bool)
        last_of_bin[:-1] = bin_of_pair[1:] != bin_of_pair[:-1]
        ends = torch.nonzero(last_of_bin).squeeze(1) + 1  # pair index after each bin's last pair
        ends_c = csum[ends - 1].cpu().numpy()
        ends = ends.cpu().numpy()
        start, base = 0, 0
        while start < row_of_pair.numel():
            k = int(np.searchsorted(ends_c, base + pixel_pairs, side="right"))
            stop = int(ends[max(k - 1, int(np.searchsorted(ends, start, side="right")))])
            _blend_pixel_pairs(g, bin_of_pair[start:stop], row_of_pair[start:stop], t_pair, ntx, W, feat, out)
            base = int(csum[stop - 1])
            start = stop
        ids_t = torch.as_tensor(np.arange(n) if ids is None else np.asarray(ids, np.int64), device=dev)
        gid = ids_t[g["index"]]
        mr = out["max_row"]
        out["max_row"] = torch.where(mr >= 0, gid[torch.clamp_min(mr, 0)], mr)

    def image(x):
        return np.ascontiguousarray(x.cpu().numpy())

    weights = None
    if want_weights:
        weights = np.zeros(n, np.float64)
        if "weight_sums" in out:
            weights[g["index"].cpu().numpy()] = out["weight_sums"].cpu().numpy()
    return RenderPartial(
        color=image(out["color"]),
        transmittance=image(out["T"]),
        depth=image(out["depth"]),
        max_weight=image(out["max_weight"]),
        max_id=image(out["max_row"]),
        feature=image(out["feature"]) if features is not None else None,
    ), weights
