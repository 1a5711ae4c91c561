"""Pixel-set helpers of click-to-select: grow, shrink, well-spread prompt points, the pixel nearest a mask's
centre. Pure functions of [H, W] bool masks; pixel (i, j) (column i, row j) has its centre at
(i + 0.5, j + 0.5), the convention of qg_dist.cameras.model and of SAM's prompts (qg_dist.segment.sam_onnx).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

_SQUARE = np.ones((3, 3), bool)

MAX_SAMPLE = 4096  # pixels farthest-point sampling looks at (a strided subset of a larger mask)


def _crop(mask: np.ndarray, margin: int) -> tuple[slice, slice] | None:
    rows = np.flatnonzero(mask.any(axis=1))
    if not len(rows):
        return None
    cols = np.flatnonzero(mask[rows[0]:rows[-1] + 1].any(axis=0))
    h, w = mask.shape
    return (slice(max(rows[0] - margin, 0), min(rows[-1] + 1 + margin, h)),
            slice(max(cols[0] - margin, 0), min(cols[-1] + 1 + margin, w)))


def dilate(mask: np.ndarray, r: int) -> np.ndarray:
    """``mask`` grown by ``r`` pixels (Chebyshev: a (2r + 1)^2 square), computed on its bounding box."""
    mask = np.asarray(mask, bool)
    box = _crop(mask, r + 1) if r > 0 else None
    if box is None:
        return mask.copy()
    out = np.zeros_like(mask)
    out[box] = ndimage.binary_dilation(mask[box], _SQUARE, iterations=int(r))
    return out


def erode(mask: np.ndarray, r: int) -> np.ndarray:
    """``mask`` shrunk by ``r`` pixels (the frame's outside counts as outside the mask)."""
    mask = np.asarray(mask, bool)
    box = _crop(mask, 1) if r > 0 else None
    if box is None:
        return mask.copy()
    out = np.zeros_like(mask)
    out[box] = ndimage.binary_erosion(mask[box], _SQUARE, iterations=int(r), border_value=0)
    return out


def centre_pixel(mask: np.ndarray) -> tuple[float, float]:
    """(x, y) centre of the mask pixel nearest the mask's centroid (ties: the first in row-major order);
    ValueError for an empty mask. The click a benchmark makes for "one click on the object"."""
    ys, xs = np.nonzero(np.asarray(mask, bool))
    if not len(xs):
        raise ValueError("centre_pixel of an empty mask")
    cx, cy = xs.mean(), ys.mean()
    k = int(np.argmin((xs - cx) ** 2 + (ys - cy) ** 2))
    return float(xs[k]) + 0.5, float(ys[k]) + 0.5


def spread_points(mask: np.ndarray, k: int) -> np.ndarray:
    """[m, 2] (x, y) pixel centres, m = min(k, pixels): farthest-point sampling over the mask's pixels,
    started at ``centre_pixel`` (a deterministic, well-spread set: each point is the mask pixel farthest
    from those chosen so far). Masks of more than ``MAX_SAMPLE`` pixels are sampled on a strided subset.
    Cost O(k * min(pixels, MAX_SAMPLE))."""
    ys, xs = np.nonzero(np.asarray(mask, bool))
    if k <= 0 or not len(xs):
        return np.zeros((0, 2))
    step = max(1, len(xs) // MAX_SAMPLE)
    pts = np.stack([xs[::step], ys[::step]], axis=1).astype(np.float64) + 0.5
    c = np.array(centre_pixel(mask))
    first = int(np.argmin(((pts - c) ** 2).sum(axis=1)))
    chosen = [first]
    d = ((pts - pts[first]) ** 2).sum(axis=1)
    while len(chosen) < min(k, len(pts)):
        nxt = int(np.argmax(d))
        if d[nxt] <= 0:
            break
        chosen.append(nxt)
        d = np.minimum(d, ((pts - pts[nxt]) ** 2).sum(axis=1))
    return pts[chosen]


def box_of(mask: np.ndarray) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1): the centres of the extreme pixels of a non-empty mask (SAM's box convention,
    qg_dist.segment.sam_refine.mask_box)."""
    from qg_dist.segment.sam_refine import mask_box

    return mask_box(mask)
