"""Pixel rects of the full image: ``(x0, y0, x1, y1)``, columns x0 .. x1-1 and rows y0 .. y1-1 (half-open).

``None`` stands for the empty rect wherever a rect may be empty (a tile that cannot reach the image).
"""

from __future__ import annotations

import math

Rect = tuple[int, int, int, int]


def union_rect(a: Rect | None, b: Rect | None) -> Rect | None:
    """The smallest rect holding both (None is the empty rect)."""
    if a is None or b is None:
        return a if b is None else b
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


def intersect_rect(a: Rect | None, b: Rect | None) -> Rect | None:
    if a is None or b is None:
        return None
    r = (max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3]))
    return r if r[0] < r[2] and r[1] < r[3] else None


def clip_rect(x0: float, y0: float, x1: float, y1: float, width: int, height: int) -> Rect | None:
    """Rect holding every pixel i, j with x0 <= i <= x1, y0 <= j <= y1 (continuous bounds in pixel-index
    units), clipped to a ``width`` x ``height`` image; None when that is empty."""
    x0, x1 = (min(max(float(x), -1.0), width + 1.0) for x in (x0, x1))
    y0, y1 = (min(max(float(y), -1.0), height + 1.0) for y in (y0, y1))
    ix0, iy0 = max(0, math.floor(x0)), max(0, math.floor(y0))
    ix1, iy1 = min(width, math.ceil(x1) + 1), min(height, math.ceil(y1) + 1)
    if ix0 >= ix1 or iy0 >= iy1:
        return None
    return (ix0, iy0, ix1, iy1)


def rect_mask(rect: Rect | None, width: int, height: int):
    """bool [height, width]: the pixels of ``rect`` (none for None)."""
    import numpy as np

    out = np.zeros((height, width), bool)
    if rect is not None:
        x0, y0, x1, y1 = rect
        out[y0:y1, x0:x1] = True
    return out
