"""Seeded mask degradations, reproducing the paper's robustness study and real segmenter errors.

Applied in this order to each view's mask: drop (the whole mask is lost with probability ``drop``), erode
then dilate (square structuring element of radius px), spurious blobs (``blobs`` filled discs per view at
random places, radius 2-6% of the image's smaller side). The random stream depends on (seed, view index,
query), so results do not depend on view order or batching.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Degradation:
    dilate: int = 0  # pixels
    erode: int = 0  # pixels
    drop: float = 0.0  # probability that a view's mask is lost entirely
    blobs: int = 0  # spurious blobs added per view
    seed: int = 0

    @property
    def active(self) -> bool:
        return bool(self.dilate or self.erode or self.drop or self.blobs)

    def apply(self, mask: np.ndarray, view_index: int, text: str) -> np.ndarray:
        if not self.active:
            return mask
        key = zlib.crc32(text.encode("utf-8"))
        rng = np.random.default_rng([self.seed, view_index, key])
        if self.drop and rng.random() < self.drop:
            return np.zeros_like(mask)
        out = mask.copy()
        if self.erode or self.dilate:
            from scipy import ndimage  # only degraded runs pay its import
        if self.erode:
            out = ndimage.binary_erosion(out, structure=np.ones((2 * self.erode + 1,) * 2, bool))
        if self.dilate:
            out = ndimage.binary_dilation(out, structure=np.ones((2 * self.dilate + 1,) * 2, bool))
        h, w = out.shape
        yy, xx = np.mgrid[0:h, 0:w]
        for _ in range(self.blobs):
            r = rng.uniform(0.02, 0.06) * min(h, w)
            cy, cx = rng.uniform(0, h), rng.uniform(0, w)
            out |= (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
        return out
