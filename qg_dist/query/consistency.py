"""Multi-view mask consistency: does a Gaussian's centre project into the query's masks in the views that see it?

For one query and one instance, the views that vote are the views whose mask covers the instance (its core
wins pixels inside the mask there: a view whose mask is elsewhere, a blob, another object, says nothing
about this instance). Each such view votes on a candidate centre x when x is visible in it (its Gaussian
wins a pixel of the view) or, for a Gaussian no voting view shows (interiors, hidden sides: what completion
adds), when x projects into the frame at all: project x (pinhole, OpenCV axes, pixel i covers [i, i + 1));
a centre in front of the camera (z > 0.2) inside the frame is *in* when it lands in the mask grown by the
view's boundary band (qg_dist/query/lift.py: the band is where segmenters err), else *out*. Out votes carry
the view's negative weight (``negative_weight``: a mask that is all boundary says nothing about what lies
beyond it). The score is

    s(x) = in(x) / (in(x) + sum of out weights(x))        (NaN where no view votes)

the visual-hull membership of space carving made soft and occlusion-aware: an object's Gaussians project
into its masks in the views that show them, a piece of another structure that a spurious blob or a wrong
cluster brought along projects outside them, and so does the ground or wall completion's hull would sweep
in between. ``consistent(x) = s(x) >= threshold`` (NaN passes: no evidence).

A mask is modal: it covers what the view shows of the instance, not what lies behind something else. So a
view casts no out vote on a Gaussian it does not show where what it shows at that pixel lies in front of
it, by more than ``margin`` of its depth (the view's per-pixel winner depth, candidates.winner_depth, when
known): a building's lower walls behind the buildings across the street, the far side of a car behind a
tree. That view cannot say whether the Gaussian is the instance's; a pixel showing something farther away
(the ground beside a car) can, and still votes out.

Cost: O(points x views) projections, vectorised per view; memory O(points + one mask).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.query.lift import boundary_band
from qg_dist.render.project import Z_NEAR
from qg_dist.util.sorted_sets import IdTable, in_sorted, sorted_unique
from qg_dist.util.radix import group_by_key


@dataclass
class ViewMask:
    camera: Camera
    grown: np.ndarray  # [H, W] bool: the mask with its boundary band
    against: float  # weight of an out vote (lift.negative_weight)
    inside: np.ndarray  # [m] int64 sorted: the Gaussians winning pixels inside the mask
    visible: np.ndarray  # [k] int64 sorted: the Gaussians winning any pixel of the view
    depth: np.ndarray | None = None  # [H, W] float16: each pixel's winner's camera z (None: no occlusion test)
    margin: float = 0.0  # relative: what the view shows lies in front of x when its depth < z(x) (1 - margin)


def view_mask(camera: Camera, mask: np.ndarray, band: int, against: float, inside: np.ndarray,
              visible: np.ndarray, *, depth: np.ndarray | None = None, margin: float = 0.0) -> ViewMask:
    m = np.asarray(mask, bool)
    return ViewMask(camera, m | boundary_band(m, band), float(against), inside, visible, depth, float(margin))


def covering(views: list[ViewMask], core: np.ndarray, *, min_share: float = 0.02, min_count: int = 3) -> list[ViewMask]:
    """The views whose mask covers the instance ``core`` (ids): its Gaussians win pixels inside the mask, at
    least ``min_count`` of them or ``min_share`` of the core, whichever is fewer."""
    core = sorted_unique(core)
    need = max(1, min(min_count, int(np.ceil(min_share * len(core)))))
    return [vm for vm in views if in_sorted(vm.inside, core).sum() >= need]


def covering_many(views: list[ViewMask], cores: list[np.ndarray], *, min_share: float = 0.02,
                  min_count: int = 3) -> list[list[ViewMask]]:
    """``[covering(views, c) for c in cores]`` for disjoint cores (a category query's instances), in one
    pass over each view's mask Gaussians: a table of which core each id is in, then a count per core per
    view. Cost O(sum of the views' mask Gaussians + ids) instead of that per core."""
    cores = [sorted_unique(c) for c in cores]
    if len(cores) <= 1:
        return [covering(views, c, min_share=min_share, min_count=min_count) for c in cores]
    need = np.array([max(1, min(min_count, int(np.ceil(min_share * len(c))))) for c in cores])
    try:
        table = IdTable.of_groups(cores, expected_lookups=sum(len(vm.inside) for vm in views))
    except ValueError:  # cores that share ids: one at a time
        return [covering(views, c, min_share=min_share, min_count=min_count) for c in cores]
    out: list[list[ViewMask]] = [[] for _ in cores]
    for vm in views:
        lab = table.lookup(vm.inside)
        counts = np.bincount(lab[lab >= 0], minlength=len(cores))
        for k in np.flatnonzero(counts >= need):
            out[k].append(vm)
    return out


class GroupCovering:
    """``covering(views, core)`` for many cores, each inside one of disjoint ``groups`` (ids; a category
    query's phase-1 clusters, whose cores shrink through the later stages): each view's mask Gaussians are
    split by group once, so a core's covering reads only its own group's share of each view. The same views
    as ``covering``: a core inside group k has exactly the mask Gaussians of group k in common with a view."""

    def __init__(self, views: list[ViewMask], groups: list[np.ndarray], *, min_share: float = 0.02,
                 min_count: int = 3):
        self.min_share, self.min_count = min_share, min_count
        self.parts: list[list[tuple[ViewMask, np.ndarray]]] = [[] for _ in groups]
        if not groups:
            return
        table = IdTable.of_groups([sorted_unique(g) for g in groups],
                                  expected_lookups=sum(len(vm.inside) for vm in views))
        for vm in views:  # stable: each group's ids stay sorted
            grouped, bounds = group_by_key(table.lookup(vm.inside), vm.inside, len(groups))
            for k in np.flatnonzero(bounds[1:] > bounds[:-1]).tolist():
                self.parts[k].append((vm, grouped[bounds[k]:bounds[k + 1]]))

    def covering(self, k: int, core: np.ndarray) -> list[ViewMask]:
        """= ``covering(views, core)`` for ``core`` (ids) inside group ``k``."""
        core = sorted_unique(core)
        need = max(1, min(self.min_count, int(np.ceil(self.min_share * len(core)))))
        return [vm for vm, ids in self.parts[k] if in_sorted(ids, core).sum() >= need]


def project_pixels(points: np.ndarray, cam: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(column [n] int64, row [n] int64, in_frame [n] bool) of world points [n, 3] in ``cam``."""
    p = np.asarray(points, np.float64) @ np.asarray(cam.R, np.float64).T + np.asarray(cam.t, np.float64)
    z = p[:, 2]
    front = z > Z_NEAR
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.floor(cam.fx * p[:, 0] / z + cam.ppx)
        v = np.floor(cam.fy * p[:, 1] / z + cam.ppy)
    ok = front & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    return np.where(ok, u, 0).astype(np.int64), np.where(ok, v, 0).astype(np.int64), ok


def consistency_reference(ids: np.ndarray, points: np.ndarray, views: list[ViewMask], *,
                          occlusion: bool = False) -> np.ndarray:
    """[n] float64 score s(x) of the Gaussians ``ids`` at centres ``points`` [n, 3] over the voting ``views``
    (module docstring; ``occlusion``: with the views' occlusion test where they know their depth); NaN where
    no view votes. Numpy, view by view: the reference of ``consistency``."""
    n = len(ids)
    seen = [in_sorted(ids, vm.visible) for vm in views]  # occlusion: who each view shows
    shown = np.any(seen, axis=0) if seen else np.zeros(n, bool)
    vin = np.zeros(n)
    vout = np.zeros(n)
    for vm, vis in zip(views, seen):
        i, j, ok = project_pixels(points, vm.camera)
        ok &= vis | ~shown  # a Gaussian some view shows votes only where it is shown
        hit = ok & vm.grown[j, i]
        miss = ok & ~hit
        if occlusion and vm.depth is not None:  # what the view shows there lies in front of one it does not
            z = vm.camera.depth(points)
            far = np.asarray(vm.depth, np.float16)[j, i].astype(np.float64)  # half precision, as the kernel reads
            miss &= ~(~vis & (far < z * (1.0 - vm.margin)))
        vin += hit
        vout += miss * vm.against
    with np.errstate(invalid="ignore", divide="ignore"):
        return vin / (vin + vout)


@nb.njit(parallel=True, cache=True, nogil=True)
def _seen(ids, visible):  # [n] ids sorted ascending -> bool [n]: which are in ``visible`` (sorted, unique)
    # a merge of the two sorted arrays, in blocks of ids (each block finds its start in ``visible`` by one
    # binary search): O(n + visible) instead of O(n log visible) (= in_sorted, which it is tested against)
    n, m = ids.shape[0], visible.shape[0]
    out = np.zeros(n, np.bool_)
    block = 4096
    for b in nb.prange((n + block - 1) // block):
        i, stop = b * block, min(n, (b + 1) * block)
        lo, hi = 0, m
        x = ids[i]
        while lo < hi:
            mid = (lo + hi) >> 1
            if visible[mid] < x:
                lo = mid + 1
            else:
                hi = mid
        j = lo
        while i < stop and j < m:
            if visible[j] < ids[i]:
                j += 1
            else:
                out[i] = visible[j] == ids[i]
                i += 1
    return out


@nb.njit(cache=True, nogil=True, inline="always")
def _half(b):  # the float value of IEEE 754 half-precision bits b (uint16): numba has no float16
    e = (b >> 10) & 0x1F
    m = b & 0x3FF
    if e == 0:
        v = m * 5.9604644775390625e-08  # 2^-24: subnormal
    elif e == 31:
        v = np.inf if m == 0 else np.nan
    else:
        v = (1.0 + m / 1024.0) * 2.0 ** (int(e) - 15)
    return -v if (b >> 15) & 1 else v


@nb.njit(parallel=True, cache=True, nogil=True)
def _vote(pts, ok, vis, g, depth, keep, rot, trans, fx, fy, ppx, ppy, against, z_near, vin, vout):
    # one view's in / out votes on the points allowed to vote (``ok``), added to vin / vout; g: [H, W] of
    # the camera (consistency checks it); depth: [H, W] uint16, the half-precision bits of each pixel's
    # winner depth, or [0, 0] for no occlusion test: an out vote on a point the view does not show (not
    # vis) is dropped where the winner's depth < z * keep (keep = 1 - margin)
    h, w = g.shape
    occl = depth.shape[0] > 0
    for i in nb.prange(pts.shape[0]):
        if not ok[i]:
            continue
        x, y, z = float(pts[i, 0]), float(pts[i, 1]), float(pts[i, 2])
        cz = rot[2, 0] * x + rot[2, 1] * y + rot[2, 2] * z + trans[2]
        if not cz > z_near:
            continue
        cx = rot[0, 0] * x + rot[0, 1] * y + rot[0, 2] * z + trans[0]
        cy = rot[1, 0] * x + rot[1, 1] * y + rot[1, 2] * z + trans[1]
        u = math.floor(fx * cx / cz + ppx)
        r = math.floor(fy * cy / cz + ppy)
        if not (0 <= u < w and 0 <= r < h):
            continue
        if g[int(r), int(u)]:
            vin[i] += 1.0
        elif not (occl and not vis[i] and _half(depth[int(r), int(u)]) < cz * keep):
            vout[i] += against


_NO_DEPTH = np.zeros((0, 0), np.uint16)


def consistency(ids: np.ndarray, points: np.ndarray, views: list[ViewMask], *, occlusion: bool = False) -> np.ndarray:
    """[n] float64 score s(x) of the Gaussians ``ids`` at centres ``points`` [n, 3] over the voting ``views``
    (module docstring; ``occlusion``: with the views' occlusion test where they know their depth); NaN where
    no view votes. Numba kernels view by view, parallel over the points (the
    same sums in the same order as ``consistency_reference``, which they are tested against). Cost
    O(views (n + visible))."""
    n = len(ids)
    if n == 0 or not views:
        return np.full(n, np.nan)
    ids = np.ascontiguousarray(ids, np.int64)
    pts = np.ascontiguousarray(points).reshape(-1, 3)
    if n > 1 and not bool(np.all(ids[1:] >= ids[:-1])):  # the merge needs sorted ids: score them in order
        order = np.argsort(ids, kind="stable")
        out = np.empty(n)
        out[order] = consistency(ids[order], pts[order], views, occlusion=occlusion)
        return out
    seen = [_seen(ids, np.ascontiguousarray(vm.visible, np.int64)) for vm in views]  # occlusion
    shown = np.logical_or.reduce(seen)
    vin, vout = np.zeros(n), np.zeros(n)
    for vm, vis in zip(views, seen):
        cam = vm.camera
        if vm.grown.shape != (cam.height, cam.width):
            raise ValueError(f"view {cam.name}: mask {vm.grown.shape} is not the camera's {(cam.height, cam.width)}")
        use = occlusion and vm.depth is not None
        if use and vm.depth.shape != vm.grown.shape:
            raise ValueError(f"view {cam.name}: depth {vm.depth.shape} is not the camera's {(cam.height, cam.width)}")
        depth = _NO_DEPTH if not use else np.ascontiguousarray(vm.depth, np.float16).view(np.uint16)
        _vote(pts, vis | ~shown, vis, np.ascontiguousarray(vm.grown, np.bool_), depth, 1.0 - float(vm.margin),
              np.asarray(cam.R, np.float64), np.asarray(cam.t, np.float64).reshape(3), float(cam.fx),
              float(cam.fy), float(cam.ppx), float(cam.ppy), float(vm.against), float(Z_NEAR), vin, vout)
    with np.errstate(invalid="ignore", divide="ignore"):
        return vin / (vin + vout)


def consistent(ids: np.ndarray, points: np.ndarray, views: list[ViewMask], threshold: float, *,
               occlusion: bool = False) -> np.ndarray:
    """bool [n]: Gaussians whose score reaches ``threshold`` (one no view votes on passes: no evidence)."""
    s = consistency(ids, points, views, occlusion=occlusion)
    return np.isnan(s) | (s >= threshold)
