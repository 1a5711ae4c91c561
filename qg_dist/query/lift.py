"""Lift 2D masks to Gaussians through the max-weight map (DESIGN.md, method step 2; the paper's Algorithm 1).

Every mask pixel votes for the Gaussian holding its largest blending weight: P_v = {max_id(p) : M_v(p)}.
``view_votes`` also counts, per Gaussian, the pixels it wins outside the mask — the negative evidence the
recall completion and the vote-purity filter use — leaving out a boundary band of ``band`` pixels around
the mask: a mask's edge is where every segmenter errs (a real one by a cell of its low-resolution logits, an
eroded one by the erosion), so the pixels just outside it are no evidence against a Gaussian. Sparse
throughout (np.unique on the pixels), so the cost is O(pixels log pixels) per view whatever the scene size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from qg_dist.util.sorted_sets import dense_fits


@dataclass
class Votes:
    ids: np.ndarray  # [k] int64 sorted unique Gaussian ids that won any pixel of the view
    inside: np.ndarray  # [k] int64 pixels won inside the mask
    outside: np.ndarray  # [k] pixels won outside the mask and its boundary band (float when weighted)


def boundary_band(mask: np.ndarray, band: int) -> np.ndarray:
    """[H, W] bool: the pixels outside ``mask`` within ``band`` pixels of it (Chebyshev distance: the mask
    dilated by a (2 band + 1)^2 square, minus the mask). A numba kernel on the mask's box grown by the band
    (nothing grows beyond it): running counts over rows, then columns, O(pixels of the box) whatever the
    band; ``boundary_band_reference`` is the numpy reference."""
    m = np.asarray(mask, bool)
    band = int(band)
    if band <= 0 or not m.any():
        return np.zeros_like(m)
    rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
    r0, r1 = max(int(rows[0]) - band, 0), min(int(rows[-1]) + band + 1, m.shape[0])
    c0, c1 = max(int(cols[0]) - band, 0), min(int(cols[-1]) + band + 1, m.shape[1])
    out = np.zeros_like(m)
    crop = np.ascontiguousarray(m[r0:r1, c0:c1])
    out[r0:r1, c0:c1] = _square_dilate(crop, band) & ~crop
    return out


@nb.njit(cache=True, nogil=True)
def _square_dilate(m, band):
    """m dilated by the (2 band + 1)^2 square (False outside): a window count along each row, then one
    along the columns kept for all columns at once while the rows are swept (row-major: each pass reads and
    writes whole rows, so the column pass vectorises and never strides across the image)."""
    h, w = m.shape
    rowgrown = np.zeros((h, w), np.uint8)
    for i in range(h):
        count = 0  # True pixels in columns [j - band, j + band] of row i
        for j in range(min(band, w)):
            count += m[i, j]
        for j in range(w):
            if j + band < w:
                count += m[i, j + band]
            if j - band - 1 >= 0:
                count -= m[i, j - band - 1]
            rowgrown[i, j] = count > 0
    out = np.zeros((h, w), np.bool_)
    count = np.zeros(w, np.int32)  # per column: rowgrown pixels in rows [i - band, i + band]
    for i in range(min(band, h)):
        for j in range(w):
            count[j] += rowgrown[i, j]
    for i in range(h):
        if i + band < h:
            for j in range(w):
                count[j] += rowgrown[i + band, j]
        if i - band - 1 >= 0:
            for j in range(w):
                count[j] -= rowgrown[i - band - 1, j]
        for j in range(w):
            out[i, j] = count[j] > 0
    return out


def boundary_band_reference(mask: np.ndarray, band: int) -> np.ndarray:
    """``boundary_band`` in numpy on the whole frame, one pixel per step: the reference."""
    m = np.asarray(mask, bool)
    band = int(band)
    if band <= 0 or not m.any():
        return np.zeros_like(m)
    grown = m.copy()
    for _ in range(band):  # one pixel per step, rows then columns: a square after band steps
        g = grown.copy()
        g[1:] |= grown[:-1]
        g[:-1] |= grown[1:]
        h = g.copy()
        h[:, 1:] |= g[:, :-1]
        h[:, :-1] |= g[:, 1:]
        grown = h
    return grown & ~m


def _erode(m: np.ndarray) -> np.ndarray:
    """One step of erosion by the 3x3 square (False outside the image)."""
    e = m.copy()
    e[1:] &= m[:-1]
    e[:-1] &= m[1:]
    e[0] = e[-1] = False
    f = e.copy()
    f[:, 1:] &= e[:, :-1]
    f[:, :-1] &= e[:, 1:]
    f[:, 0] = f[:, -1] = False
    return f


def negative_weight(mask: np.ndarray, band: int) -> float:
    """How much a view's pixels outside its mask count against Gaussians: 0 for a mask that is all boundary
    (its inscribed Chebyshev radius r <= band: its shape is uncertain by the band everywhere, so where the
    object lies beyond it is unknown), rising linearly to 1 at r >= 2 band (a mask thick enough that its
    outline means something). Positive evidence always counts. r is the number of 3x3 erosions (False
    outside the image) the mask survives non-empty, capped at 2 band; k erosions leave a pixel exactly
    where the (2k + 1)^2 square around it lies inside the image and the mask, which ``_square_fits`` finds
    in one pass over run lengths that stops at the first such square: a thin mask is settled by the test
    at k = band + 1, a thick one by k = 2 band (both passes stop early), the rest by a bisection between
    (``negative_weight_reference`` erodes step by step)."""
    m = np.asarray(mask, bool)
    if band <= 0:
        return 1.0
    if m.size == 0 or not _square_fits(m, band + 1):
        return 0.0  # r <= band
    if _square_fits(m, 2 * band):
        return 1.0
    lo, hi = band + 1, 2 * band  # r >= lo, r < hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _square_fits(m, mid):
            lo = mid
        else:
            hi = mid
    return float(np.clip((lo - band) / band, 0.0, 1.0))


@nb.njit(cache=True, nogil=True)
def _square_fits(m, k):
    """Whether some (2k + 1)^2 square of pixels lies inside the image and ``m`` (= k 3x3 erosions of m,
    False outside the image, leave a pixel): per row the run of True ending at each column, per column the
    run of rows whose run there reaches 2k + 1."""
    h, w = m.shape
    side = 2 * k + 1
    if side > h or side > w:
        return False
    tall = np.zeros(w, np.int32)  # per column: consecutive rows so far whose row run there is >= side
    for i in range(h):
        run = 0
        for j in range(w):
            run = run + 1 if m[i, j] else 0
            if run >= side:
                tall[j] += 1
                if tall[j] >= side:
                    return True
            else:
                tall[j] = 0
    return False


def negative_weight_reference(mask: np.ndarray, band: int) -> float:
    """``negative_weight`` by erosion, one 3x3 step at a time: the reference."""
    m = np.asarray(mask, bool)
    if band <= 0:
        return 1.0
    r = 0
    while m.any() and r < 2 * band:
        m = _erode(m)
        r += 1 if m.any() else 0
    return float(np.clip((r - band) / band, 0.0, 1.0))


def auto_band(width: int, height: int) -> int:
    """The boundary band a view of this size gets by default: about 1.5 cells of a SAM-style decoder's
    256-cell logits along the long side (what a real segmenter's boundary is off by), at least 2 pixels."""
    return max(2, int(round(max(width, height) / 160)))


def view_votes(max_id: np.ndarray, mask: np.ndarray, band: int = 0) -> Votes:
    """Pixels each Gaussian wins inside the mask, and outside it beyond a ``band``-pixel boundary band."""
    if max_id.shape != mask.shape:
        raise ValueError(f"mask shape {mask.shape} differs from the max-weight map's {max_id.shape}")
    flat, m = max_id.ravel(), mask.ravel()
    valid = flat >= 0
    ids, inv = np.unique(flat[valid], return_inverse=True)
    inside = np.bincount(inv, weights=m[valid], minlength=len(ids)).astype(np.int64)
    near = np.bincount(inv, weights=boundary_band(mask, band).ravel()[valid], minlength=len(ids)).astype(np.int64)
    total = np.bincount(inv, minlength=len(ids)).astype(np.int64)
    return Votes(ids.astype(np.int64), inside, total - inside - near)


@nb.njit(cache=True, nogil=True)
def _accumulate(ids, inside, outside, seen, acc_in, acc_out):
    """One view's votes added to tables indexed by id."""
    for k in range(ids.shape[0]):
        i = ids[k]
        seen[i] = True
        acc_in[i] += inside[k]
        acc_out[i] += outside[k]


def merge_votes(parts: list[Votes]) -> Votes:
    """Sum votes over views (sparse ids; each part's ids unique). Dense accumulators indexed by id when the
    ids allow (util/sorted_sets.dense_fits: many views of a scene up to ~10^6), else a sort of all ids; the
    same sums either way (each id's terms added in view order)."""
    parts = [p for p in parts if len(p.ids)]
    if not parts:
        return Votes(np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, np.int64))
    top = max(int(p.ids.max()) for p in parts)
    if min(int(p.ids.min()) for p in parts) >= 0 and dense_fits(top, sum(len(p.ids) for p in parts)):
        seen, acc_in, acc_out = np.zeros(top + 1, bool), np.zeros(top + 1), np.zeros(top + 1)
        for p in parts:  # each id's terms added in view order (= the numpy accumulation this replaced)
            _accumulate(np.asarray(p.ids, np.int64), np.asarray(p.inside, np.float64),
                        np.asarray(p.outside, np.float64), seen, acc_in, acc_out)
        uniq = np.flatnonzero(seen)
        return Votes(uniq, acc_in[uniq].astype(np.int64), acc_out[uniq])
    ids = np.concatenate([p.ids for p in parts])
    uniq, inv = np.unique(ids, return_inverse=True)
    inside = np.bincount(inv, weights=np.concatenate([p.inside for p in parts]), minlength=len(uniq))
    outside = np.bincount(inv, weights=np.concatenate([p.outside for p in parts]), minlength=len(uniq))
    return Votes(uniq, inside.astype(np.int64), outside)
