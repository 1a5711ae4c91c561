"""What a real reconstruction has besides clean surfaces: low-opacity floaters, semi-transparent haze, and
the large faint blobs trained scenes put in the sky (or on a room's missing ceiling). All background (-1).

Budgets are fractions of N (a cloud patch's weight is resolved in ``layout.finalize``)."""

from __future__ import annotations

import numpy as np

from qg_dist.synth.layout import Layout
from qg_dist.synth.primitives import Material

FLOATERS = 0.008  # share of N
HAZE = 0.002
SKY = 0.001


def add_nuisances(L: Layout, ground_lo, ground_hi, *, outdoor: bool, height: float | None = None) -> None:
    """Floaters near the ground up to ``height`` (default: 25 m outdoors, 2.5 m indoors), haze in the lower
    part, and (outdoors) sky blobs above the tallest buildings."""
    lo, hi = np.asarray(ground_lo, np.float64), np.asarray(ground_hi, np.float64)
    h = height if height is not None else (25.0 if outdoor else 2.5)
    scale = 1.0 if outdoor else 0.1
    L.add_cloud(lo + [0, 0, 0.3 * scale], [hi[0], hi[1], lo[2] + h],
                Material((0.55, 0.55, 0.55), noise=0.12, alpha=(0.01, 0.2)), FLOATERS,
                (0.03 * scale, 0.35 * scale))
    L.add_cloud(lo, [hi[0], hi[1], lo[2] + 0.5 * h], Material((0.82, 0.86, 0.92), noise=0.04, alpha=(0.005, 0.04)),
                HAZE, (1.5 * scale, 6.0 * scale))
    if outdoor:
        top = float(L.bounds_max[2]) if L.bounds_max is not None else 60.0
        L.add_cloud([lo[0] - 40, lo[1] - 40, top], [hi[0] + 40, hi[1] + 40, top + 60],
                    Material((0.62, 0.75, 0.9), noise=0.05, alpha=(0.01, 0.05)), SKY, (4.0, 14.0))
