"""The numba CPU rasterizer (the default backend): same answer as :mod:`qg_dist.render.reference`, fast.

Pipeline for one view, every stage a numba kernel parallel over Gaussians or screen bins (16x16-pixel
blocks; "tile" in this package means a kd-tree tile of a store):

1. ``prepare`` (once per scene, reusable as a :class:`PreparedScene`): float64 3D covariances,
   opacities and each Gaussian's largest scale.
2. ``cull``: view depth of every centre, the near-plane and opacity < 1/255 culls, and a conservative
   screen-box cull from the largest scale (no covariance work yet).
3. ``sort``: a stable LSD radix sort of the survivors' float64 depths (ties keep input order, exactly
   the reference's order) and its inverse.
4. ``project`` (input order, so scene arrays stream): EWA covariance, conic, radius, SH colour and the
   splat's pixel rect: the 3-sigma box clipped to the bounding box of the ellipse where
   ``alpha >= 1/255`` can hold (nothing outside it can be blended, so the clip changes no pixel); one
   80-byte record per splat (conic float64, the rest float32). The 16x16 px bins its support meets are
   found here, once (exact min of the quadratic form over each bin's part of the rect), kept as a bit
   mask, and counted per (input chunk, depth chunk, bin).
5. ``bin``: prefix sums of those counts, then each depth chunk fills its own slots walking its splats
   front to back: every bin list is in depth order with no per-pair sort.
6. ``blend``: bins in parallel (largest lists first, round robin over chunks); per bin the splats are
   walked front to back, each over the rows of its rect that meet its ellipse; a row is one branch-free
   loop over 4, 8 or 16 lanes (``_blend_row``: pixels outside the rect, outside the ellipse or already done
   are masked, not branched on; each width its own loop of constant trip count), which LLVM vectorises:
   ~40% less blend time than a scalar loop over the row's exact span. A row whose span holds only done
   pixels is skipped (a 16-bit live mask per bin row; a third of the rows of an aerial city view), a
   clipped splat's row (sort-last cells) is first cut to the one interval of pixels where its depth point
   stays in the cell (``_clip_span``), and the bin stops once all its pixels are done.

Memory: O(N) per-Gaussian arrays, O(pairs) int32 bin lists and the output images; per thread one bin of
state (a flat float64 array of 10 x 256 slots and a 16-row live mask, plus 256 x F feature sums when F > 1). Never N x pixels. Precision: geometry, sort keys and conics float64, the rest of a splat record
float32 (its centre relative to its rect corner), per-pixel arithmetic float64.
"""

from __future__ import annotations

import math
import time

import numba as nb
import numpy as np
from numba import njit, prange

from qg_dist.cameras.model import Camera
from qg_dist.render.reference import pixel_ray_geometry
from qg_dist.render.project import ALPHA_MAX, ALPHA_MIN, DILATION, FOV_CLAMP, T_MIN, Z_NEAR
from qg_dist.render.sh import SH_C0, SH_C1, SH_C2, SH_C3
from qg_dist.render.types import RenderPartial
from qg_dist.scene.model import GaussianScene

BIN = 16
_NREC = 20  # float32 slots per splat record (80 bytes)
# record slots: the conic as float64 (the quadratic form cancels badly in float32 for long thin splats),
# read through a float64 view of the record; the rest float32
_CA, _CB, _CC = 0, 1, 2  # float64 view slots (float32 slots 0-7; view slot 3 unused)
_X0, _X1, _Y0, _Y1, _UO, _VO, _OP, _PMIN, _CR, _CG, _CBL, _Z = range(8, 20)
_PMIN_MARGIN = 1e-4  # the stored log-threshold is this much more permissive than the exact one
_C2_0, _C2_1, _C2_2, _C2_3, _C2_4 = SH_C2
_C3_0, _C3_1, _C3_2, _C3_3, _C3_4, _C3_5, _C3_6 = SH_C3


class PreparedScene:
    """Per-scene activations for rendering many views of one scene with the numba backend.

    Holds float64 3D covariances [N, 6] (xx, xy, xz, yy, yz, zz), activated opacities [N], the largest
    linear scale [N] and the log-alpha cut-off -log(255 opacity) [N]: 72 bytes per Gaussian, besides the
    scene's own positions and SH (not copied when already contiguous float32). ``render_partial(prepare(
    scene), cam)`` equals ``render_partial(scene, cam)``; the scene must not change while prepared.
    """

    BYTES_PER_ROW = 72  # cov3d 48 + opacity, max_scale and pmin 8 each (what __init__ allocates)

    def __init__(self, scene: GaussianScene):
        self.scene = scene
        self.n = len(scene)
        self.positions = np.ascontiguousarray(scene.positions, np.float32)
        self.sh = np.ascontiguousarray(scene.sh, np.float32)
        self.sh_degree = scene.sh_degree
        self.cov3d = np.empty((self.n, 6), np.float64)
        self.opacity = np.empty(self.n, np.float64)
        self.max_scale = np.empty(self.n, np.float64)
        self.pmin = np.empty(self.n, np.float64)  # the blend's log-alpha cut-off, -log(255 opacity)
        if self.n:
            _activate(
                np.ascontiguousarray(scene.scales, np.float32),
                np.ascontiguousarray(scene.quats, np.float32),
                np.ascontiguousarray(scene.opacity, np.float32),
                self.cov3d,
                self.opacity,
                self.max_scale,
                self.pmin,
            )

    def __len__(self) -> int:
        return self.n


def prepare(scene: GaussianScene | PreparedScene) -> PreparedScene:
    return scene if isinstance(scene, PreparedScene) else PreparedScene(scene)


# ---------------------------------------------------------------------------------------------------------
# kernels
# ---------------------------------------------------------------------------------------------------------


@njit(parallel=True, cache=True, error_model="numpy")
def _activate(log_scales, quats, logit, cov_out, opac_out, smax_out, pmin_out):
    for i in prange(log_scales.shape[0]):
        sx = math.exp(2.0 * np.float64(log_scales[i, 0]))
        sy = math.exp(2.0 * np.float64(log_scales[i, 1]))
        sz = math.exp(2.0 * np.float64(log_scales[i, 2]))
        qw, qx, qy, qz = (np.float64(quats[i, 0]), np.float64(quats[i, 1]),
                          np.float64(quats[i, 2]), np.float64(quats[i, 3]))
        nrm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw /= nrm
        qx /= nrm
        qy /= nrm
        qz /= nrm
        r00 = 1 - 2 * (qy * qy + qz * qz)
        r01 = 2 * (qx * qy - qw * qz)
        r02 = 2 * (qx * qz + qw * qy)
        r10 = 2 * (qx * qy + qw * qz)
        r11 = 1 - 2 * (qx * qx + qz * qz)
        r12 = 2 * (qy * qz - qw * qx)
        r20 = 2 * (qx * qz - qw * qy)
        r21 = 2 * (qy * qz + qw * qx)
        r22 = 1 - 2 * (qx * qx + qy * qy)
        cov_out[i, 0] = r00 * r00 * sx + r01 * r01 * sy + r02 * r02 * sz
        cov_out[i, 1] = r00 * r10 * sx + r01 * r11 * sy + r02 * r12 * sz
        cov_out[i, 2] = r00 * r20 * sx + r01 * r21 * sy + r02 * r22 * sz
        cov_out[i, 3] = r10 * r10 * sx + r11 * r11 * sy + r12 * r12 * sz
        cov_out[i, 4] = r10 * r20 * sx + r11 * r21 * sy + r12 * r22 * sz
        cov_out[i, 5] = r20 * r20 * sx + r21 * r21 * sy + r22 * r22 * sz
        opac_out[i] = 1.0 / (1.0 + math.exp(-np.float64(logit[i])))
        smax_out[i] = math.sqrt(max(sx, max(sy, sz)))
        pmin_out[i] = -math.log(255.0 * opac_out[i]) - _PMIN_MARGIN  # the blend skips power < pmin


@njit(parallel=True, cache=True, error_model="numpy")
def _cull(pos, smax, opac, cam, keep, zbuf):
    """keep[i] = 1 when Gaussian i may touch the image: z > near, opacity >= 1/255, and a conservative
    screen box (largest scale, bound on the clamped Jacobian, dilation) meets the image."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = cam[0], cam[1], cam[2], cam[3], cam[4], cam[5], cam[6], cam[7], cam[8]
    t0, t1, t2 = cam[9], cam[10], cam[11]
    fx, fy, ppx, ppy, W, H, limx, limy = cam[12], cam[13], cam[14], cam[15], cam[16], cam[17], cam[18], cam[19]
    jn = math.sqrt(2.0 + limx * limx + limy * limy) * max(fx, fy)  # |J| * z is at most this
    for i in prange(pos.shape[0]):
        px, py, pz = np.float64(pos[i, 0]), np.float64(pos[i, 1]), np.float64(pos[i, 2])
        z = r20 * px + r21 * py + r22 * pz + t2
        zbuf[i] = z
        if not (z > Z_NEAR) or not (opac[i] >= ALPHA_MIN):
            keep[i] = 0
            continue
        x = r00 * px + r01 * py + r02 * pz + t0
        y = r10 * px + r11 * py + r12 * pz + t1
        u = fx * x / z + ppx
        v = fy * y / z + ppy
        s = jn * smax[i] / z
        rb = 3.0 * math.sqrt(s * s + 2.0 * DILATION + 0.33) + 2.0
        if u + rb >= 0.0 and u - rb <= W and v + rb >= 0.0 and v - rb <= H:
            keep[i] = 1
        else:
            keep[i] = 0


@njit(cache=True)
def _u64_digit(k, shift):
    return np.int64((k >> np.uint64(shift)) & np.uint64(255))


@njit(cache=True)
def _radix_argsort(keys):
    """Stable argsort of uint64 keys (LSD radix, 8-bit digits; passes whose digit is constant skipped).

    Serial on purpose: ~3 ns per key and pass, and no thread barriers (16 of them cost more than the
    sort when the machine is shared)."""
    n = keys.shape[0]
    idx = np.arange(n).astype(np.int32)
    kc = keys.copy()
    kt = np.empty_like(kc)
    it = np.empty_like(idx)
    hist = np.zeros((8, 256), np.int64)
    for i in range(n):  # all eight histograms in one read
        k = kc[i]
        for p in range(8):
            hist[p, _u64_digit(k, 8 * p)] += 1
    for p in range(8):
        if hist[p].max() == n:
            continue
        run = 0
        for d in range(256):
            h = hist[p, d]
            hist[p, d] = run
            run += h
        shift = 8 * p
        for i in range(n):
            d = _u64_digit(kc[i], shift)
            j = hist[p, d]
            hist[p, d] = j + 1
            kt[j] = kc[i]
            it[j] = idx[i]
        kc, kt = kt, kc
        idx, it = it, idx
    return idx


@njit(cache=True, error_model="numpy")
def _splat(j, i, pos, cov, opac, pmins, sh, degree, cam, rec, rec64):
    """Write the record of Gaussian i into rec[j]; False (and an empty rect) when it cannot be seen."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = cam[0], cam[1], cam[2], cam[3], cam[4], cam[5], cam[6], cam[7], cam[8]
    t0, t1, t2 = cam[9], cam[10], cam[11]
    fx, fy, ppx, ppy, W, H, limx, limy = cam[12], cam[13], cam[14], cam[15], cam[16], cam[17], cam[18], cam[19]
    cx, cy, cz = cam[20], cam[21], cam[22]
    for s in range(_NREC):
        rec[j, s] = 0.0
    rec[j, _X0] = 1.0  # empty rect until proven otherwise
    px, py, pz = np.float64(pos[i, 0]), np.float64(pos[i, 1]), np.float64(pos[i, 2])
    x = r00 * px + r01 * py + r02 * pz + t0
    y = r10 * px + r11 * py + r12 * pz + t1
    z = r20 * px + r21 * py + r22 * pz + t2
    u = fx * x / z + ppx
    v = fy * y / z + ppy
    tx = min(limx, max(-limx, x / z)) * z
    ty = min(limy, max(-limy, y / z)) * z
    j00 = fx / z
    j02 = -fx * tx / (z * z)
    j11 = fy / z
    j12 = -fy * ty / (z * z)
    # M = J @ R (2 x 3); cov2d = M Sigma M^T
    m00 = j00 * r00 + j02 * r20
    m01 = j00 * r01 + j02 * r21
    m02 = j00 * r02 + j02 * r22
    m10 = j11 * r10 + j12 * r20
    m11 = j11 * r11 + j12 * r21
    m12 = j11 * r12 + j12 * r22
    sxx, sxy, sxz, syy, syz, szz = cov[i, 0], cov[i, 1], cov[i, 2], cov[i, 3], cov[i, 4], cov[i, 5]
    a0 = sxx * m00 + sxy * m01 + sxz * m02
    a1 = sxy * m00 + syy * m01 + syz * m02
    a2 = sxz * m00 + syz * m01 + szz * m02
    b0 = sxx * m10 + sxy * m11 + sxz * m12
    b1 = sxy * m10 + syy * m11 + syz * m12
    b2 = sxz * m10 + syz * m11 + szz * m12
    ca = m00 * a0 + m01 * a1 + m02 * a2 + DILATION
    cb = m00 * b0 + m01 * b1 + m02 * b2
    cc = m10 * b0 + m11 * b1 + m12 * b2 + DILATION
    det = ca * cc - cb * cb
    if not (det > 0.0):
        return False
    ia = cc / det
    ib = -cb / det
    ic = ca / det
    mid = 0.5 * (ca + cc)
    lam1 = mid + math.sqrt(max(0.1, mid * mid - det))
    r = math.ceil(3.0 * math.sqrt(lam1))
    o = opac[i]
    pmin = pmins[i]
    kq = -2.0 * pmin  # Q = -2 power <= kq on the support
    # bounding box of that ellipse (half-widths sqrt(kq * cov_xx), sqrt(kq * cov_yy)), inside the 3-sigma box
    ex = min(r, math.sqrt(kq * ca) * (1.0 + 1e-4) + 1e-3)
    ey = min(r, math.sqrt(kq * cc) * (1.0 + 1e-4) + 1e-3)
    x0 = max(0.0, math.ceil(u - ex - 0.5))
    x1 = min(W - 1.0, math.floor(u + ex - 0.5))
    y0 = max(0.0, math.ceil(v - ey - 0.5))
    y1 = min(H - 1.0, math.floor(v + ey - 0.5))
    if not (x0 <= x1 and y0 <= y1 and math.isfinite(ia) and math.isfinite(ib) and math.isfinite(ic)):
        return False
    dx = px - cx
    dy = py - cy
    dz = pz - cz
    dn = math.sqrt(dx * dx + dy * dy + dz * dz)
    dx /= dn
    dy /= dn
    dz /= dn
    xx = dx * dx
    yy = dy * dy
    zz = dz * dz
    xy = dx * dy
    yz = dy * dz
    xz = dx * dz
    # basis values (0 above the scene's degree), then one dot product per channel
    b1 = b2 = b3 = b4 = b5 = b6 = b7 = b8 = b9 = b10 = b11 = b12 = b13 = b14 = b15 = 0.0
    if degree > 0:
        b1 = -SH_C1 * dy
        b2 = SH_C1 * dz
        b3 = -SH_C1 * dx
    if degree > 1:
        b4 = _C2_0 * xy
        b5 = _C2_1 * yz
        b6 = _C2_2 * (2.0 * zz - xx - yy)
        b7 = _C2_3 * xz
        b8 = _C2_4 * (xx - yy)
    if degree > 2:
        b9 = _C3_0 * dy * (3.0 * xx - yy)
        b10 = _C3_1 * xy * dz
        b11 = _C3_2 * dy * (4.0 * zz - xx - yy)
        b12 = _C3_3 * dz * (2.0 * zz - 3.0 * xx - 3.0 * yy)
        b13 = _C3_4 * dx * (4.0 * zz - xx - yy)
        b14 = _C3_5 * dz * (xx - yy)
        b15 = _C3_6 * dx * (xx - 3.0 * yy)
    for ch in range(3):
        val = SH_C0 * sh[i, 0, ch]
        if degree > 0:
            val += b1 * sh[i, 1, ch] + b2 * sh[i, 2, ch] + b3 * sh[i, 3, ch]
        if degree > 1:
            val += (b4 * sh[i, 4, ch] + b5 * sh[i, 5, ch] + b6 * sh[i, 6, ch] + b7 * sh[i, 7, ch]
                    + b8 * sh[i, 8, ch])
        if degree > 2:
            val += (b9 * sh[i, 9, ch] + b10 * sh[i, 10, ch] + b11 * sh[i, 11, ch] + b12 * sh[i, 12, ch]
                    + b13 * sh[i, 13, ch] + b14 * sh[i, 14, ch] + b15 * sh[i, 15, ch])
        rec[j, _CR + ch] = max(val + 0.5, 0.0)
    rec[j, _X0] = x0
    rec[j, _X1] = x1
    rec[j, _Y0] = y0
    rec[j, _Y1] = y1
    rec[j, _UO] = u - x0
    rec[j, _VO] = v - y0
    rec64[j, _CA] = ia
    rec64[j, _CB] = ib
    rec64[j, _CC] = ic
    rec[j, _OP] = o
    rec[j, _PMIN] = pmin
    rec[j, _Z] = z
    return True


@njit(cache=True)
def _quad_min_rect(A, B, C, xa, xb, ya, yb):
    """min over [xa, xb] x [ya, yb] of A x^2 + 2 B x y + C y^2 (A, C > 0, AC > B^2)."""
    if xa <= 0.0 <= xb and ya <= 0.0 <= yb:
        return 0.0
    best = np.inf
    for e in (xa, xb):
        y = min(yb, max(ya, -B * e / C))
        best = min(best, A * e * e + 2.0 * B * e * y + C * y * y)
    for f in (ya, yb):
        x = min(xb, max(xa, -B * f / A))
        best = min(best, A * x * x + 2.0 * B * x * f + C * f * f)
    return best


@njit(cache=True)
def _hits_bin(rec, rec64, k, tx, ty):
    """Whether splat k's support can reach a pixel centre of bin (tx, ty) (conservative)."""
    x0 = np.float64(rec[k, _X0])
    y0 = np.float64(rec[k, _Y0])
    pxa = max(x0, tx * BIN)
    pxb = min(np.float64(rec[k, _X1]), tx * BIN + BIN - 1.0)
    pya = max(y0, ty * BIN)
    pyb = min(np.float64(rec[k, _Y1]), ty * BIN + BIN - 1.0)
    uo = np.float64(rec[k, _UO])
    vo = np.float64(rec[k, _VO])
    kq = -2.0 * np.float64(rec[k, _PMIN])
    kq = kq * (1.0 + 1e-4) + 1e-4
    q = _quad_min_rect(rec64[k, _CA], rec64[k, _CB], rec64[k, _CC],
                       pxa - x0 + 0.5 - uo, pxb - x0 + 0.5 - uo, pya - y0 + 0.5 - vo, pyb - y0 + 0.5 - vo)
    return q <= kq


_MASK_BINS = 63  # boxes of up to this many bins keep their hit set as a bit mask


@njit(parallel=True, cache=True, error_model="numpy")
def _project(vis, rank, pos, cov, opac, pmins, sh, degree, cam, ntx, nty, nch, rec, binfo):
    """Records rec[j] for Gaussians vis[j] (input order), each splat's bin box and bin-hit mask in binfo[j],
    and counts[c, d, bin]: hits from input chunk c among the splats of depth chunk d."""
    m = vis.shape[0]
    nbins = ntx * nty
    step = (m + nch - 1) // nch
    counts = np.zeros((nch, nch, nbins), np.int32)
    rec64 = rec.view(np.float64)
    for c in prange(nch):
        for j in range(c * step, min(m, (c + 1) * step)):
            if not _splat(j, vis[j], pos, cov, opac, pmins, sh, degree, cam, rec, rec64):
                binfo[j, 0] = -1
                continue
            d = rank[j] // step
            tx0 = int(rec[j, _X0]) // BIN
            tx1 = int(rec[j, _X1]) // BIN
            ty0 = int(rec[j, _Y0]) // BIN
            ty1 = int(rec[j, _Y1]) // BIN
            tw = tx1 - tx0 + 1
            th = ty1 - ty0 + 1
            binfo[j, 0] = tx0 | (ty0 << 16) | (tw << 32) | (th << 48)
            mask = 0
            if tw * th == 1:
                mask = 1
                counts[c, d, ty0 * ntx + tx0] += 1
            else:
                b = 0
                for ty in range(ty0, ty1 + 1):
                    for tx in range(tx0, tx1 + 1):
                        if _hits_bin(rec, rec64, j, tx, ty):
                            counts[c, d, ty * ntx + tx] += 1
                            if b < _MASK_BINS:
                                mask |= 1 << b
                        b += 1
            binfo[j, 1] = mask
    return counts


@njit(cache=True)
def _offsets(counts):
    """bin_ptr [nbins + 1] and the first slot of each depth chunk in each bin, [nch, nbins]."""
    nch = counts.shape[0]
    nbins = counts.shape[2]
    bin_ptr = np.zeros(nbins + 1, np.int64)
    start = np.zeros((nch, nbins), np.int64)
    run = 0
    for t in range(nbins):
        bin_ptr[t] = run
        for d in range(nch):
            start[d, t] = run
            for c in range(nch):
                run += counts[c, d, t]
    bin_ptr[nbins] = run
    return bin_ptr, start


@njit(parallel=True, cache=True)
def _fill(perm, rec, binfo, start, ntx, npairs):
    """Tile lists in depth order: each depth chunk fills its own slots, walking its splats front to back."""
    m = perm.shape[0]
    nch = start.shape[0]
    step = (m + nch - 1) // nch
    bin_list = np.empty(npairs, np.int32)
    rec64 = rec.view(np.float64)
    for d in prange(nch):
        cur = start[d].copy()
        for k in range(d * step, min(m, (d + 1) * step)):
            j = perm[k]
            w0 = binfo[j, 0]
            if w0 < 0:
                continue
            tx0 = w0 & 0xFFFF
            ty0 = (w0 >> 16) & 0xFFFF
            tw = (w0 >> 32) & 0xFFFF
            th = (w0 >> 48) & 0xFFFF
            mask = binfo[j, 1]
            b = 0
            for ty in range(ty0, ty0 + th):
                for tx in range(tx0, tx0 + tw):
                    if b < _MASK_BINS:
                        hit = (mask >> b) & 1
                    else:
                        hit = 1 if _hits_bin(rec, rec64, j, tx, ty) else 0
                    if hit:
                        t = ty * ntx + tx
                        bin_list[cur[t]] = j
                        cur[t] += 1
                    b += 1
    return bin_list


@njit(parallel=True, cache=True)
def _inverse(perm):
    rank = np.empty_like(perm)
    for k in prange(perm.shape[0]):
        rank[perm[k]] = k
    return rank


_LN2 = math.log(2.0)
_POW2_EIGHTHS = np.array([2.0 ** (-m / 8.0) for m in range(512)])


@njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _exp_neg(x):
    """exp(x) for -44 < x <= 0 with relative error < 2e-9 and no libm call (keeps the blend loop in
    registers): x = r - m ln2 / 8 with |r| <= ln2 / 16, a degree-4 polynomial times a table of 2^(-m/8)."""
    m = int(-x * (8.0 / _LN2) + 0.5)
    r = x + m * (_LN2 / 8.0)
    return (1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0))))) * _POW2_EIGHTHS[m & 511]


_BLEND_CHUNKS = 64  # bin groups handed to the threads
_BATCH = 128  # records copied to a local buffer at a time (independent loads overlap; the blend then hits L1)


_NPX = BIN * BIN
# per-bin pixel state, one flat float64 array S[slot * 256 + p] per thread: one base pointer and constant
# slot offsets, so the row loops below vectorise with no alias checks
_S_T, _S_R, _S_G, _S_B, _S_D, _S_MW, _S_MI, _S_DONE, _S_W, _S_F0 = range(10)
_S_NSLOT = 10  # _S_F0: the feature sums when there is exactly one channel (else a pixel-major array)
# slot _S_W holds 16 values for the current row: each pixel's weight


@njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _lanes(S, width, x0, row, lx0, lx1, offx, ca, hyy, hxy, pmin, op, cr, cg, cbl, z, kkf, f0):
    """The lanes [x0, x0 + width) of bin row ``row`` (see ``_blend_row``). Inlined with a literal ``width``
    at each call site, so LLVM sees a constant trip count and picks the vector width for it."""
    nb = 0
    ns = 0
    for k in range(width):
        lx = x0 + k
        p = row + lx
        dx = lx + offx
        power = -0.5 * ca * dx * dx + hyy - hxy * dx
        alpha = min(ALPHA_MAX, op * _exp_neg(min(0.0, max(power, pmin))))
        tp = S[_S_T * _NPX + p]
        dn = S[_S_DONE * _NPX + p]
        ok = ((lx >= lx0) & (lx <= lx1) & (dn == 0.0) & (power <= 0.0)
              & (power >= pmin) & (alpha >= ALPHA_MIN))
        test_t = tp * (1.0 - alpha)
        stop = ok & (test_t < T_MIN)
        bl = ok & (test_t >= T_MIN)
        w = alpha * tp if bl else 0.0
        S[_S_T * _NPX + p] = test_t if bl else tp
        S[_S_DONE * _NPX + p] = 1.0 if stop else dn
        S[_S_R * _NPX + p] += w * cr
        S[_S_G * _NPX + p] += w * cg
        S[_S_B * _NPX + p] += w * cbl
        S[_S_D * _NPX + p] += w * z
        if f0 is not None:  # pruned at compile time when f0 is None
            S[_S_F0 * _NPX + p] += w * f0
        mw = S[_S_MW * _NPX + p]
        better = w > mw
        S[_S_MW * _NPX + p] = w if better else mw
        mi = S[_S_MI * _NPX + p]  # loaded unconditionally: a load under a branch would stop the vectorising
        S[_S_MI * _NPX + p] = kkf if better else mi
        S[_S_W * _NPX + lx] = w
        nb += 1 if bl else 0
        ns += 1 if stop else 0
    return nb, ns


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _blend_row(S, ly, lx0, lx1, offx, ca, hyy, hxy, pmin, op, cr, cg, cbl, z, kkf, f0):
    """Splat over bin row ``ly``: the pixels in [lx0, lx1] take part. One
    branch-free loop over a window of 4, 8 or 16 lanes covering [lx0, lx1] (a third of the rows span <= 8
    pixels), which LLVM vectorises. Each width is its own loop with a constant trip count: with one loop
    over a run-time width, a CPU whose vectors hold 8 float64 (AVX-512) ran the 4-lane windows through
    the scalar remainder, and the blend took 25-30% longer (BENCHMARKS.md, "2026-12-25 morning"). The
    weights land in slot _S_W (over the window), and with ``f0`` (one feature channel's value; None: no
    such channel, a separate compiled version) w f0 in slot _S_F0. Returns (blends, pixels ended)."""
    span = lx1 - lx0 + 1
    row = (ly & (BIN - 1)) * BIN  # provably in [0, 240]: no negative-index wraparound, consecutive lanes
    if span <= 4:  # the window [x0, x0 + width) covers [lx0, lx1]
        return _lanes(S, 4, min(lx0, BIN - 4) & (BIN - 1), row, lx0, lx1, offx, ca, hyy, hxy, pmin, op, cr, cg,
                      cbl, z, kkf, f0)
    if span <= 8:
        return _lanes(S, 8, min(lx0, BIN - 8) & (BIN - 1), row, lx0, lx1, offx, ca, hyy, hxy, pmin, op, cr, cg,
                      cbl, z, kkf, f0)
    return _lanes(S, 16, 0, row, lx0, lx1, offx, ca, hyy, hxy, pmin, op, cr, cg, cbl, z, kkf, f0)


@njit(cache=True, error_model="numpy")
def _in_cell(zc, gi, gj, geo, lo, hi):
    """Whether a clipped splat's depth point on the ray of pixel (gi, gj) lies in [lo, hi). No fast-math
    (no fused multiply-adds): the reference evaluates the same expression, bit for bit."""
    inside = True
    for c3 in range(3):
        xc = zc * (geo[2, c3] + gi * geo[0, c3] + gj * geo[1, c3]) + geo[3, c3]
        inside = inside & (xc >= lo[c3]) & (xc < hi[c3])
    return inside


@njit(cache=True, error_model="numpy")
def _clip_span(zc, gi0, gj, geo, lo, hi, lx0, lx1):
    """The pixels [a, b] of [lx0, lx1] on a bin row (gi0, gj: the image coordinates of its first pixel)
    where a clipped splat may contribute; a > b when none. They are an interval: along a row each
    coordinate of the depth point is a monotone function of the pixel (every rounded step is monotone), so
    each of the six bounds holds on a prefix or a suffix. Scanned in from both ends with the exact test."""
    a = lx0
    while a <= lx1 and not _in_cell(zc, gi0 + a, gj, geo, lo, hi):
        a += 1
    b = lx1
    while b > a and not _in_cell(zc, gi0 + b, gj, geo, lo, hi):
        b -= 1
    return a, b


@njit(cache=True)
def _reset_bin(S, fe):
    """The pixel state of an empty bin: T = 1, nothing blended, every pixel live, no max-weight id."""
    for p in range(_NPX):
        S[_S_T * _NPX + p] = 1.0
        S[_S_MI * _NPX + p] = -1.0
    for p in range(_NPX):
        S[_S_R * _NPX + p] = 0.0
        S[_S_G * _NPX + p] = 0.0
        S[_S_B * _NPX + p] = 0.0
        S[_S_D * _NPX + p] = 0.0
        S[_S_MW * _NPX + p] = 0.0
        S[_S_DONE * _NPX + p] = 0.0
    fe[:] = 0.0
    for p in range(_NPX):
        S[_S_F0 * _NPX + p] = 0.0


@njit(cache=True)
def _splat_features(feat, kk, fbuf, fnz):
    """Record kk's channels into fbuf and the indices of its non-zero ones into fnz; returns their count."""
    nnz = 0
    for f in range(feat.shape[1]):
        fbuf[f] = feat[kk, f]
        if fbuf[f] != 0.0:
            fnz[nnz] = f
            nnz += 1
    return nnz


@njit(cache=True)
def _write_bin(S, fe, ids_sorted, bx, by, tw, th, out_color, out_T, out_depth, out_mw, out_mi, out_feat):
    """A finished bin's pixels into the output images (max-weight record rows mapped to ids)."""
    nf = out_feat.shape[2]
    for ly in range(th):
        for lx in range(tw):
            p = ly * BIN + lx
            yy = by + ly
            xx = bx + lx
            out_T[yy, xx] = S[_S_T * _NPX + p]
            out_color[yy, xx, 0] = S[_S_R * _NPX + p]
            out_color[yy, xx, 1] = S[_S_G * _NPX + p]
            out_color[yy, xx, 2] = S[_S_B * _NPX + p]
            out_depth[yy, xx] = S[_S_D * _NPX + p]
            out_mw[yy, xx] = S[_S_MW * _NPX + p]
            mip = int(S[_S_MI * _NPX + p])
            out_mi[yy, xx] = ids_sorted[mip] if mip >= 0 else -1
            if nf == 1:
                out_feat[yy, xx, 0] = S[_S_F0 * _NPX + p]
            else:
                for f in range(nf):
                    out_feat[yy, xx, f] = fe[p, f]


@njit(parallel=True, cache=True, error_model="numpy", fastmath={"contract"})
def _blend(rec, feat, ids_sorted, bin_ptr, bin_list, bin_order, ntx, W, H, nch,
           out_color, out_T, out_depth, out_mw, out_mi, out_feat, stats, pair_w, clipf, z64, geo, lo, hi):
    """pair_w: [pairs] float64 zeros to receive each (bin, splat) pair's summed blend weight, or [0].
    clipf: [m] uint8 per record row, or [0] for no clipping: a flagged splat contributes at pixel (i, j) only
    where the point at its depth ``z64`` on the pixel's ray, z (geo[2] + i geo[0] + j geo[1]) + geo[3],
    lies in [lo, hi) (sort-last cells, qg_dist/sortlast/render.py)."""
    nbins = bin_order.shape[0]
    any_clip = clipf.shape[0] > 0
    want_w = pair_w.shape[0] > 0
    nf = feat.shape[1]
    for c in prange(nch):  # chunk c takes bins c, c + nch, ... of the largest-first order
        S = np.empty(_S_NSLOT * _NPX)
        live = np.zeros(BIN, np.int64)  # per bin row, bit lx set while pixel (lx, row) is not done
        fe = np.empty((_NPX, nf))  # the bin's feature sums, pixel-major: one splat's channels are contiguous
        fbuf = np.empty(max(nf, 1))
        fnz = np.empty(max(nf, 1), np.int64)  # the splat's non-zero channels
        buf = np.empty((_BATCH, _NREC), np.float32)
        buf64 = buf.view(np.float64)
        for q in range(c, nbins, nch):
            bi = bin_order[q]
            ty = bi // ntx
            tx = bi - ty * ntx
            bx = tx * BIN
            by = ty * BIN
            tw = min(BIN, W - bx)
            th = min(BIN, H - by)
            _reset_bin(S, fe)
            for ly in range(BIN):
                live[ly] = (1 << tw) - 1 if ly < th else 0
            n_live = tw * th
            n_eval = 0
            n_blend = 0
            g0 = bin_ptr[bi]
            g1 = bin_ptr[bi + 1]
            for gb in range(g0, g1, _BATCH):
                if n_live == 0:
                    break
                ge = min(g1, gb + _BATCH)
                for g in range(gb, ge):
                    kk = bin_list[g]
                    for s in range(_NREC):
                        buf[g - gb, s] = rec[kk, s]
                for g in range(gb, ge):
                    if n_live == 0:
                        break
                    b = g - gb
                    gx0 = int(buf[b, _X0])
                    gy0 = int(buf[b, _Y0])
                    lx0 = max(gx0, bx) - bx
                    lx1 = min(int(buf[b, _X1]), bx + tw - 1) - bx
                    ly0 = max(gy0, by) - by
                    ly1 = min(int(buf[b, _Y1]), by + th - 1) - by
                    ca = buf64[b, _CA]
                    cb = buf64[b, _CB]
                    cc = buf64[b, _CC]
                    op = np.float64(buf[b, _OP])
                    pmin = np.float64(buf[b, _PMIN])
                    cr = np.float64(buf[b, _CR])
                    cg = np.float64(buf[b, _CG])
                    cbl = np.float64(buf[b, _CBL])
                    z = np.float64(buf[b, _Z])
                    offx = bx - gx0 + 0.5 - np.float64(buf[b, _UO])
                    offy = by - gy0 + 0.5 - np.float64(buf[b, _VO])
                    kq = -2.0 * pmin * (1.0 + 1e-5) + 1e-5
                    dsc0 = cb * cb - ca * cc
                    kk = bin_list[g]
                    kkf = np.float64(kk)
                    nnz = _splat_features(feat, kk, fbuf, fnz)
                    clipped = any_clip and clipf[kk] != 0
                    zc = z64[kk] if clipped else 0.0
                    wsum = 0.0
                    for ly in range(ly0, ly1 + 1):
                        dy = ly + offy
                        if dsc0 * dy * dy + ca * kq < 0.0:  # the row misses the ellipse where power >= pmin
                            continue
                        hyy = -0.5 * cc * dy * dy
                        hxy = cb * dy
                        row = (ly & (BIN - 1)) * BIN  # non-negative for numba: the loops below vectorise
                        rx0, rx1 = lx0, lx1
                        if clipped:  # only the pixels where its depth point stays in the cell
                            rx0, rx1 = _clip_span(zc, np.float64(bx), np.float64(by + ly), geo, lo, hi, lx0, lx1)
                            if rx0 > rx1:
                                continue
                        if live[ly & (BIN - 1)] & (((1 << (rx1 + 1)) - 1) ^ ((1 << rx0) - 1)) == 0:
                            continue  # every pixel of the span is done: the row would change nothing
                        n_eval += rx1 - rx0 + 1
                        if nf == 1:  # a single query's label channel rides in the vector loop
                            nb_row, ns_row = _blend_row(S, ly, rx0, rx1, offx, ca, hyy, hxy, pmin, op, cr, cg, cbl, z,
                                                    kkf, fbuf[0])
                        else:
                            nb_row, ns_row = _blend_row(S, ly, rx0, rx1, offx, ca, hyy, hxy, pmin, op, cr, cg, cbl, z,
                                                    kkf, None)
                        n_blend += nb_row
                        n_live -= ns_row
                        if ns_row > 0:
                            bits = 0
                            for lx in range(tw):
                                if S[_S_DONE * _NPX + row + lx] == 0.0:
                                    bits |= 1 << lx
                            live[ly & (BIN - 1)] = bits
                        if nb_row > 0:
                            if want_w:
                                for lx in range(rx0, rx1 + 1):
                                    wsum += S[_S_W * _NPX + lx]
                            if nf > 1 and nnz > 0:  # only its non-zero channels: label sets are sparse
                                for lx in range(rx0, rx1 + 1):
                                    w = S[_S_W * _NPX + lx]
                                    if w > 0.0:
                                        for i in range(nnz):
                                            f = fnz[i]
                                            fe[row + lx, f] += w * fbuf[f]
                    if want_w:
                        pair_w[g] = wsum
            stats[bi, 0] = n_eval
            stats[bi, 1] = n_blend
            _write_bin(S, fe, ids_sorted, bx, by, tw, th, out_color, out_T, out_depth, out_mw, out_mi, out_feat)


# ---------------------------------------------------------------------------------------------------------
# driver
# ---------------------------------------------------------------------------------------------------------


def _camera_vector(cam: Camera) -> np.ndarray:
    R = np.asarray(cam.R, np.float64)
    t = np.asarray(cam.t, np.float64)
    return np.concatenate([
        R.reshape(9), t,
        [cam.fx, cam.fy, cam.ppx, cam.ppy, float(cam.width), float(cam.height),
         FOV_CLAMP * cam.tan_fovx, FOV_CLAMP * cam.tan_fovy],
        cam.center,
    ]).astype(np.float64)


def render_partial_cpu(
    scene: GaussianScene | PreparedScene,
    cam: Camera,
    *,
    features: np.ndarray | None = None,  # [N, F]
    ids: np.ndarray | None = None,  # [N] int64
    timings: dict | None = None,  # filled with seconds per stage (and counts) when given
    clip: np.ndarray | None = None,  # [N] bool: these contribute only inside [box_lo, box_hi) (sort-last cells)
    box_lo: np.ndarray | None = None,  # [3] world, -inf allowed
    box_hi: np.ndarray | None = None,  # [3] world, +inf allowed
) -> RenderPartial:
    return _render(scene, cam, features, ids, timings, False, clip, box_lo, box_hi)[0]


def gaussian_weight_sums_cpu(scene: GaussianScene | PreparedScene, cam: Camera) -> np.ndarray:
    """[N] float64: each Gaussian's blend weight w summed over all pixels of the view."""
    return _render(scene, cam, None, None, None, True)[1]


def _render(scene, cam, features, ids, timings, want_weights, clip=None, box_lo=None, box_hi=None):
    clock = time.perf_counter
    t_start = clock()
    ps = prepare(scene)
    t_prep = clock()
    n = ps.n
    H, W = cam.height, cam.width
    nthreads = nb.get_num_threads()
    nchunks = 2 * max(1, nthreads)
    camv = _camera_vector(cam)

    keep = np.empty(n, np.uint8)
    zbuf = np.empty(n, np.float64)
    if n:
        _cull(ps.positions, ps.max_scale, ps.opacity, camv, keep, zbuf)
    vis = np.flatnonzero(keep)  # record row j <-> Gaussian vis[j]
    m = len(vis)
    t_cull = clock()

    if m:
        keys = zbuf[vis]  # all > Z_NEAR > 0: their IEEE bits sort like the values
        perm = _radix_argsort(keys.view(np.uint64))  # record rows in depth order, ties by index
        rank = _inverse(perm)
    else:
        perm = rank = np.zeros(0, np.int32)
    t_sort = clock()

    ntx = (W + BIN - 1) // BIN
    nty = (H + BIN - 1) // BIN
    rec = np.empty((m, _NREC), np.float32)
    binfo = np.empty((m, 2), np.int64)
    counts = _project(vis, rank, ps.positions, ps.cov3d, ps.opacity, ps.pmin, ps.sh, ps.sh_degree, camv, ntx, nty,
                      nchunks, rec, binfo)
    t_proj = clock()

    bin_ptr, start = _offsets(counts)
    bin_list = _fill(perm, rec, binfo, start, ntx, int(bin_ptr[-1]))
    cost = np.diff(bin_ptr)
    bin_order = np.argsort(-cost, kind="stable").astype(np.int64)
    t_bin = clock()

    if features is not None:
        feats = np.asarray(features, np.float32)  # [N, F]
        feat_sorted = np.ascontiguousarray(feats[vis])
    else:
        feat_sorted = np.zeros((m, 0), np.float32)
    nf = feat_sorted.shape[1]
    ids_all = np.arange(n, dtype=np.int64) if ids is None else np.asarray(ids, np.int64)
    ids_sorted = np.ascontiguousarray(ids_all[vis]) if m else np.zeros(1, np.int64)

    out_color = np.empty((H, W, 3), np.float32)
    out_T = np.empty((H, W), np.float32)
    out_depth = np.empty((H, W), np.float32)
    out_mw = np.empty((H, W), np.float32)
    out_mi = np.empty((H, W), np.int64)
    out_feat = np.empty((H, W, nf), np.float32)
    stats = np.zeros((ntx * nty, 2), np.int64)
    pair_w = np.zeros(len(bin_list) if want_weights else 0, np.float64)
    if clip is not None and m and np.any(clip):
        clipf = np.ascontiguousarray(np.asarray(clip, np.uint8)[vis])
        z64 = np.ascontiguousarray(zbuf[vis])
        geo = pixel_ray_geometry(cam)
        lo, hi = np.asarray(box_lo, np.float64).reshape(3), np.asarray(box_hi, np.float64).reshape(3)
    else:
        clipf, z64 = np.zeros(0, np.uint8), np.zeros(0, np.float64)
        geo, lo, hi = np.zeros((4, 3)), np.zeros(3), np.zeros(3)
    _blend(rec, feat_sorted, ids_sorted, bin_ptr, bin_list, bin_order, ntx, W, H, _BLEND_CHUNKS,
           out_color, out_T, out_depth, out_mw, out_mi, out_feat, stats, pair_w, clipf, z64, geo, lo, hi)
    t_blend = clock()
    if timings is not None:
        timings.update(
            prepare=t_prep - t_start, cull=t_cull - t_prep, sort=t_sort - t_cull, project=t_proj - t_sort,
            bin=t_bin - t_proj, blend=t_blend - t_bin, total=t_blend - t_start,
            visible=m, pairs=int(bin_ptr[-1]), evals=int(stats[:, 0].sum()), blends=int(stats[:, 1].sum()),
        )
    part = RenderPartial(out_color, out_T, out_depth, out_mw, out_mi, out_feat if features is not None else None)
    weights = None
    if want_weights:
        weights = np.zeros(n, np.float64)
        weights[vis] = np.bincount(bin_list, weights=pair_w, minlength=m)
    return part, weights
