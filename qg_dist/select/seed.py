"""Seeds of click-to-select: the Gaussians a view's mask lifts, what it leaves outside, and where a set of
Gaussians shows in another view. Pure functions of a rendered view (image + max-weight map) and centres.

* ``lift_seed``: the Gaussians winning pixels of the mask shrunk by its boundary band, that win at least
  half of all their pixels of the view inside the mask (a Gaussian mostly outside is a neighbour whose
  edge the mask's boundary caught);
* ``seed_core``: the seed's main body in 3D, its largest part linked at the reducer's phase-1 eps: a
  few Gaussians of what lies behind a thin object, or a floater of the object's own label far from it,
  win pixels in other views too, and prompts put on those ask SAM for something else;
* ``ring_ids``: the Gaussians winning pixels of a ring just outside the mask: what the clicked view says
  the object is *not* (the stand under the guitar, the road under the car), the negative prompts of the
  other views;
* ``shown_pixels``: where a seed shows in another view: the pixels its Gaussians win there; where those are
  too few (the seed hidden), also the pixels inside its projected footprint whose visible Gaussian lies
  within ``near`` of a seed Gaussian (the far side of the object seen through: the front of a guitar whose
  back was clicked). A pixel whose visible Gaussian is far from every seed Gaussian is something in front
  of it, and not the seed's.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from qg_dist.cameras.model import Camera
from qg_dist.query.cluster import ClusterParams, knn_scale
from qg_dist.query.dbscan import dbscan
from qg_dist.query.views import RenderedView
from qg_dist.select.pixels import dilate, erode

LUT_MAX = 50_000_000  # scenes up to this many Gaussians label pixels through a dense id table


def lift_seed(v: RenderedView, mask: np.ndarray, *, band: int, purity: float = 0.5) -> np.ndarray:
    """Sorted int64 ids: the Gaussians winning pixels of ``erode(mask, band)`` (the mask itself when that is
    empty) and at least ``purity`` of their pixels of ``v`` inside ``mask``."""
    mask = np.asarray(mask, bool)
    core = erode(mask, band)
    if not core.any():
        core = mask
    ids, valid, inv = v.pixel_ids()
    inside = np.bincount(inv, weights=mask.ravel()[valid], minlength=len(ids))
    total = np.bincount(inv, minlength=len(ids))
    in_core = np.bincount(inv, weights=core.ravel()[valid], minlength=len(ids)) > 0
    return ids[in_core & (inside >= purity * np.maximum(total, 1))]


def seed_core(ids: np.ndarray, positions, params: ClusterParams) -> np.ndarray:
    """Sorted ids of ``ids`` (sorted) in their largest connected part: centres closer than eps are linked
    (single linkage, DBSCAN with min_samples 1), eps = ``knn_scale`` of their own centres (``params``'
    knn_k and eps_quantile: the reducer's phase-1 eps on the seed alone). Linkage, not density: a thin part
    of the object (a guitar's neck, a lamp's pole) is a chain of few neighbours and stays; what a gap
    separates goes. ``ids`` itself when they are too few (<= min_samples) to judge. O(n log n)."""
    ids = np.asarray(ids, np.int64)
    if len(ids) <= params.min_samples:
        return ids
    pts = np.asarray(positions.take(ids), np.float64)
    eps = knn_scale(pts, params.knn_k, params.eps_quantile, sample=params.sample, seed=params.seed)
    if eps <= 0:
        return ids
    lab = dbscan(pts, eps, 1)
    return ids[lab == int(np.bincount(lab).argmax())]


def ring_ids(v: RenderedView, mask: np.ndarray, *, inner: int, width: int, exclude: np.ndarray) -> np.ndarray:
    """Sorted int64 ids winning pixels between ``inner`` and ``inner + width`` pixels outside ``mask``,
    less ``exclude`` (sorted)."""
    ring = dilate(mask, inner + width) & ~dilate(mask, inner)
    ids = np.unique(v.max_id[ring])
    ids = ids[ids >= 0].astype(np.int64)
    return np.setdiff1d(ids, exclude, assume_unique=True)


def click_ids(v: RenderedView, points: np.ndarray, *, radius: int = 1) -> np.ndarray:
    """Sorted int64 ids winning the pixels within ``radius`` of each (x, y) point (e.g. negative clicks)."""
    h, w = v.max_id.shape
    out = []
    for x, y in np.asarray(points, np.float64).reshape(-1, 2):
        i, j = min(int(x), w - 1), min(int(y), h - 1)
        out.append(v.max_id[max(j - radius, 0):j + radius + 1, max(i - radius, 0):i + radius + 1].ravel())
    ids = np.unique(np.concatenate(out)) if out else np.zeros(0, np.int64)
    return ids[ids >= 0].astype(np.int64)


def project(cam: Camera, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(uv [n, 2] continuous pixel coordinates, z [n] view depth) of world points [n, 3]."""
    p = np.asarray(pts, np.float64) @ np.asarray(cam.R, np.float64).T + np.asarray(cam.t, np.float64)
    z = p[:, 2]
    zs = np.where(np.abs(z) > 1e-12, z, 1e-12)
    return np.stack([cam.fx * p[:, 0] / zs + cam.ppx, cam.fy * p[:, 1] / zs + cam.ppy], axis=1), z


class IdLabels:
    """Per-pixel lookup of two disjoint id sets (the seed, the negatives) in any view: a dense int8 table
    of the scene's N ids (N bytes) up to ``LUT_MAX``, ``np.isin`` beyond. ``of(max_id)`` -> [H, W] int8:
    1 seed, 2 negative, 0 neither."""

    def __init__(self, n: int, seed: np.ndarray, negative: np.ndarray):
        self.seed, self.negative = np.asarray(seed, np.int64), np.asarray(negative, np.int64)
        self.lut = None
        if n <= LUT_MAX:
            self.lut = np.zeros(n + 1, np.int8)  # slot n: the -1 of empty pixels
            self.lut[self.negative] = 2
            self.lut[self.seed] = 1

    def of(self, max_id: np.ndarray) -> np.ndarray:
        if self.lut is not None:  # an empty pixel's -1 indexes the table's last slot, n: neither
            return self.lut[max_id]
        out = np.zeros(max_id.shape, np.int8)
        out[np.isin(max_id, self.negative)] = 2
        out[np.isin(max_id, self.seed)] = 1
        return out


def footprint(cam: Camera, pts: np.ndarray, *, grow: int = 2) -> np.ndarray:
    """[H, W] bool: the pixels the points [n, 3] project to (in front of the camera's 0.2 near plane),
    grown by ``grow`` pixels."""
    uv, z = project(cam, pts)
    ok = (z > 0.2) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    out = np.zeros((cam.height, cam.width), bool)
    out[uv[ok, 1].astype(np.int64), uv[ok, 0].astype(np.int64)] = True
    return dilate(out, grow) if grow > 0 else out


def shown_pixels(v: RenderedView, labels: np.ndarray, seed_pos: np.ndarray, tree: cKDTree, positions, *,
                 near: float, min_direct: int) -> np.ndarray:
    """[H, W] bool: where the seed shows in ``v``. The pixels its own Gaussians win when there are at least
    ``min_direct`` of them (certain: prompts go there); else those and the pixels inside its projected
    footprint whose visible Gaussian lies within ``near`` of a seed Gaussian (the seed hidden behind its
    own object's near side: the front of a guitar whose back was clicked). ``labels``:
    ``IdLabels.of(v.max_id)``; ``seed_pos`` [n, 3] the seed's centres and ``tree`` their cKDTree;
    ``positions`` the scene's (``take``)."""
    direct = labels == 1
    if near <= 0 or int(direct.sum()) >= min_direct:
        return direct
    other = footprint(v.camera, seed_pos) & ~direct & (v.max_id >= 0)
    if not other.any():
        return direct
    u, inv = np.unique(v.max_id[other], return_inverse=True)
    dist, _ = tree.query(np.asarray(positions.take(u), np.float64), k=1, distance_upper_bound=near)
    far = np.zeros_like(other)
    far[other] = np.isfinite(dist)[inv]
    return direct | far
