"""Cheap visibility of labelled instances in cameras, and camera selection that guarantees it.

An instance (an oriented box) counts as *clearly visible* in a camera when its centre is in front of the
camera at an apparent size (geometric mean of its two largest half-extents, in pixels, at the centre's
depth) of at least ``min_px``, the camera is outside the box, and at least 2 of 5 sample points inside the
box (its centre and four points spread over it) project inside the image (a margin away from the border)
along a segment from the camera that no occluder box (buildings, buses, tree crowns, furniture; shrunk 2%)
other than its own crosses.

Camera selection (``greedy_select``): lazy greedy (submodular) picks maximising sum_i min(views_i, want);
``synth.camera_plan.plan_cameras`` uses it for the query views and for the held-out views of the evaluation
protocol (index % 8 == 0), which are perturbations of query views.

Cost: O(C * I) projections plus O(candidate pairs * 5 * occluders near the segment), in numba (threads
from SERIAL_BELOW cameras on; below that one thread, which starts in microseconds instead of milliseconds).
"""

from __future__ import annotations

import heapq
import math

import numba
import numpy as np

from qg_dist.cameras.model import Camera

HELDOUT_EVERY = 8
SERIAL_BELOW = 8  # fewer cameras than this: the one-thread kernel


def _cam_arrays(cams: list[Camera]):
    R = np.stack([np.asarray(c.R, np.float64) for c in cams]) if cams else np.zeros((0, 3, 3))
    t = np.stack([np.asarray(c.t, np.float64) for c in cams]) if cams else np.zeros((0, 3))
    intr = np.array([[c.fx, c.fy, c.ppx, c.ppy, c.width, c.height] for c in cams], np.float64).reshape(-1, 6)
    return R, t, intr


@numba.njit(cache=True)
def _segment_hits_box(p0, p1, c, h, cy, sy):
    # segment p0 -> p1 (t in [0, 1)) against box centre c, half extents h, yaw (cos cy, sin sy)
    tmin, tmax = 0.0, 0.999
    for ax in range(3):
        if ax == 0:
            a0 = cy * (p0[0] - c[0]) + sy * (p0[1] - c[1])
            a1 = cy * (p1[0] - c[0]) + sy * (p1[1] - c[1])
        elif ax == 1:
            a0 = -sy * (p0[0] - c[0]) + cy * (p0[1] - c[1])
            a1 = -sy * (p1[0] - c[0]) + cy * (p1[1] - c[1])
        else:
            a0 = p0[2] - c[2]
            a1 = p1[2] - c[2]
        d = a1 - a0
        if abs(d) < 1e-12:
            if a0 < -h[ax] or a0 > h[ax]:
                return False
        else:
            t0 = (-h[ax] - a0) / d
            t1 = (h[ax] - a0) / d
            if t0 > t1:
                t0, t1 = t1, t0
            if t0 > tmin:
                tmin = t0
            if t1 < tmax:
                tmax = t1
            if tmin > tmax:
                return False
    return True


@numba.njit(cache=True)
def _kernel_consts(orad):
    rmax = 0.0
    for o in range(orad.shape[0]):
        if orad[o] > rmax:
            rmax = orad[o]
    offs = np.array([[0.0, 0.0, 0.0], [0.35, 0.0, 0.2], [-0.35, 0.0, 0.2], [0.0, 0.35, -0.3],
                     [0.0, -0.35, -0.3]])
    return rmax, offs


@numba.njit(cache=True)
def _visibility_camera(cam, R, t, intr, ic, ih, iyaw, oc, oh, oyaw, oown, orad, order_x, ox_sorted, min_px, margin,
                       rmax, offs, out):
    I = ic.shape[0]
    fx, fy, cx, cy, W, H = intr[cam, 0], intr[cam, 1], intr[cam, 2], intr[cam, 3], intr[cam, 4], intr[cam, 5]
    eye = np.zeros(3)
    for a in range(3):
        eye[a] = -(R[cam, 0, a] * t[cam, 0] + R[cam, 1, a] * t[cam, 1] + R[cam, 2, a] * t[cam, 2])
    p = np.zeros(3)
    q = np.zeros(3)
    for i in range(I):
        for a in range(3):
            p[a] = R[cam, a, 0] * ic[i, 0] + R[cam, a, 1] * ic[i, 1] + R[cam, a, 2] * ic[i, 2] + t[cam, a]
        z = p[2]
        if z <= 0.2:
            continue
        h0, h1, h2 = ih[i, 0], ih[i, 1], ih[i, 2]
        big = max(h0, max(h1, h2))
        small = min(h0, min(h1, h2))
        mid = h0 + h1 + h2 - big - small
        reff = math.sqrt(big * mid)
        if fx * reff / z < min_px:
            continue
        ci, si = math.cos(iyaw[i]), math.sin(iyaw[i])
        # camera inside (or nearly inside) the instance box: not a usable view
        lx = ci * (eye[0] - ic[i, 0]) + si * (eye[1] - ic[i, 1])
        ly = -si * (eye[0] - ic[i, 0]) + ci * (eye[1] - ic[i, 1])
        lz = eye[2] - ic[i, 2]
        if abs(lx) < h0 * 1.05 and abs(ly) < h1 * 1.05 and abs(lz) < h2 * 1.05:
            continue
        nfree = 0
        for s in range(5):
            ox_ = offs[s, 0] * h0 * 2
            oy_ = offs[s, 1] * h1 * 2
            q[0] = ic[i, 0] + ci * ox_ - si * oy_
            q[1] = ic[i, 1] + si * ox_ + ci * oy_
            q[2] = ic[i, 2] + offs[s, 2] * h2 * 2
            zq = R[cam, 2, 0] * q[0] + R[cam, 2, 1] * q[1] + R[cam, 2, 2] * q[2] + t[cam, 2]
            if zq <= 0.2:
                continue
            uq = fx * (R[cam, 0, 0] * q[0] + R[cam, 0, 1] * q[1] + R[cam, 0, 2] * q[2] + t[cam, 0]) / zq + cx
            vq = fy * (R[cam, 1, 0] * q[0] + R[cam, 1, 1] * q[1] + R[cam, 1, 2] * q[2] + t[cam, 1]) / zq + cy
            if uq < margin * W or uq > (1 - margin) * W or vq < margin * H or vq > (1 - margin) * H:
                continue
            xlo = min(eye[0], q[0]) - rmax
            xhi = max(eye[0], q[0]) + rmax
            ylo = min(eye[1], q[1])
            yhi = max(eye[1], q[1])
            k0 = np.searchsorted(ox_sorted, xlo)
            k1 = np.searchsorted(ox_sorted, xhi, side="right")
            blocked = False
            for kk in range(k0, k1):
                o = order_x[kk]
                if oown[o] == i:
                    continue
                if oc[o, 1] + orad[o] < ylo or oc[o, 1] - orad[o] > yhi:
                    continue
                if oc[o, 0] + orad[o] < min(eye[0], q[0]) or oc[o, 0] - orad[o] > max(eye[0], q[0]):
                    continue
                if _segment_hits_box(eye, q, oc[o], oh[o], math.cos(oyaw[o]), math.sin(oyaw[o])):
                    blocked = True
                    break
            if not blocked:
                nfree += 1
                if nfree >= 2:
                    break
        if nfree >= 2:
            out[cam, i] = True


@numba.njit(parallel=True, cache=True)
def _visibility_kernel(R, t, intr, ic, ih, iyaw, oc, oh, oyaw, oown, orad, order_x, ox_sorted, min_px, margin,
                       out):
    rmax, offs = _kernel_consts(orad)
    for cam in numba.prange(R.shape[0]):
        _visibility_camera(cam, R, t, intr, ic, ih, iyaw, oc, oh, oyaw, oown, orad, order_x, ox_sorted, min_px,
                           margin, rmax, offs, out)


@numba.njit(cache=True)
def _visibility_kernel_serial(R, t, intr, ic, ih, iyaw, oc, oh, oyaw, oown, orad, order_x, ox_sorted, min_px,
                              margin, out):
    """Same as ``_visibility_kernel`` on one thread: no thread-pool start-up (a few ms on a busy machine)
    for the one or two cameras a lazy greedy step evaluates."""
    rmax, offs = _kernel_consts(orad)
    for cam in range(R.shape[0]):
        _visibility_camera(cam, R, t, intr, ic, ih, iyaw, oc, oh, oyaw, oown, orad, order_x, ox_sorted, min_px,
                           margin, rmax, offs, out)


class Scenery:
    """Instance boxes and occluder boxes as arrays (half sizes)."""

    def __init__(self, centers, sizes, yaws, occ_centers, occ_sizes, occ_yaws, occ_owner):
        self.ic = np.asarray(centers, np.float64).reshape(-1, 3)
        self.ih = np.asarray(sizes, np.float64).reshape(-1, 3) / 2
        self.iyaw = np.asarray(yaws, np.float64).reshape(-1)
        self.oc = np.asarray(occ_centers, np.float64).reshape(-1, 3)
        self.oh = np.asarray(occ_sizes, np.float64).reshape(-1, 3) / 2 * 0.98
        self.oyaw = np.asarray(occ_yaws, np.float64).reshape(-1)
        self.oown = np.asarray(occ_owner, np.int64).reshape(-1)
        self.orad = np.linalg.norm(self.oh[:, :2], axis=1) if len(self.oh) else np.zeros(0)
        self.order_x = np.argsort(self.oc[:, 0], kind="stable").astype(np.int64) if len(self.oc) else \
            np.zeros(0, np.int64)
        self.ox_sorted = self.oc[self.order_x, 0].copy() if len(self.oc) else np.zeros(0)

    def eye_blocked(self, eye) -> bool:
        """Is the point inside an occluder box (grown by 0.3 m)?"""
        if not len(self.oc):
            return False
        d = np.asarray(eye, np.float64) - self.oc
        c, s = np.cos(self.oyaw), np.sin(self.oyaw)
        lx = c * d[:, 0] + s * d[:, 1]
        ly = -s * d[:, 0] + c * d[:, 1]
        inside = (np.abs(lx) < self.oh[:, 0] + 0.3) & (np.abs(ly) < self.oh[:, 1] + 0.3) & \
            (np.abs(d[:, 2]) < self.oh[:, 2] + 0.3)
        return bool(inside.any())


def visibility_matrix(cams: list[Camera], scn: Scenery, *, min_px: float = 12.0, margin: float = 0.03,
                      batch: int = 512) -> np.ndarray:
    """[C, I] bool: instance i clearly visible in camera c (see the module docstring)."""
    I = scn.ic.shape[0]
    out = np.zeros((len(cams), I), np.bool_)
    for b in range(0, len(cams), batch):
        R, t, intr = _cam_arrays(cams[b:b + batch])
        part = np.zeros((R.shape[0], I), np.bool_)
        if I and R.shape[0]:
            kernel = _visibility_kernel if R.shape[0] >= SERIAL_BELOW else _visibility_kernel_serial
            kernel(R, t, intr, scn.ic, scn.ih, scn.iyaw, scn.oc, scn.oh, scn.oyaw, scn.oown,
                               scn.orad, scn.order_x, scn.ox_sorted, float(min_px), float(margin), part)
        out[b:b + batch] = part
    return out


def greedy_select(vis: np.ndarray, k: int, want: int, *, allowed: np.ndarray | None = None,
                  have: np.ndarray | None = None, fill: bool = True) -> list[int]:
    """Lazy greedy: pick up to k rows of ``vis`` (among ``allowed``) maximising sum_i min(views_i, want),
    starting from ``have`` views per instance; ties go to the lower index (deterministic). Once no camera
    adds anything: stop, or with ``fill`` take the rest of the allowed pool spread evenly over it."""
    C = vis.shape[0]
    allowed = np.ones(C, bool) if allowed is None else allowed.copy()
    k = min(k, int(allowed.sum()))
    cols = [np.flatnonzero(vis[c]) for c in range(C)]
    have = np.zeros(vis.shape[1], np.int64) if have is None else have.astype(np.int64).copy()
    heap = [(-len(cols[c]), int(c)) for c in np.flatnonzero(allowed)]
    heapq.heapify(heap)
    chosen: list[int] = []
    while heap and len(chosen) < k:
        neg, c = heapq.heappop(heap)
        gain = int(np.count_nonzero(have[cols[c]] < want))
        if gain == 0:
            continue
        if heap and gain < -heap[0][0]:
            heapq.heappush(heap, (-gain, c))
            continue
        chosen.append(c)
        allowed[c] = False
        have[cols[c]] += 1
    if fill and len(chosen) < k:
        rest = np.flatnonzero(allowed)
        need = k - len(chosen)
        idx = np.unique(np.linspace(0, len(rest) - 1, need).round().astype(int)) if need < len(rest) else \
            np.arange(len(rest))
        extra = [int(c) for c in rest[idx]]
        if len(extra) < need:
            sel = set(extra)
            extra += [int(c) for c in rest if c not in sel][: need - len(extra)]
        chosen += extra
    return chosen


def visibility_report(vis: np.ndarray) -> dict:
    """Per-instance view counts in a final camera list (held-out = index % 8 == 0)."""
    C = vis.shape[0]
    h = np.arange(C) % HELDOUT_EVERY == 0
    views = vis.sum(axis=0)
    qv = vis[~h].sum(axis=0)
    hv = vis[h].sum(axis=0)
    return {
        "cameras": int(C),
        "min_views": int(views.min()) if views.size else 0,
        "median_views": float(np.median(views)) if views.size else 0.0,
        "min_query_views": int(qv.min()) if qv.size else 0,
        "without_heldout_view": int(np.count_nonzero(hv == 0)),
        "below_3_views": int(np.count_nonzero(views < 3)),
    }
