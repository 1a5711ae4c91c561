"""What a render produces.

A *partial* is what one rasterization pass over a set of Gaussians leaves per pixel before any background:
premultiplied colour, remaining transmittance, the max blending weight with the id of its Gaussian, and
weight-accumulated depth / features. Sort-last compositing (tiles) folds partials front to back; a full
render is a partial of the whole scene, finished with a background.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RenderPartial:
    color: np.ndarray  # [H, W, 3] float32, sum_i w_i c_i (premultiplied)
    transmittance: np.ndarray  # [H, W] float32, prod_i (1 - a_i) over the Gaussians blended
    depth: np.ndarray  # [H, W] float32, sum_i w_i z_i
    max_weight: np.ndarray  # [H, W] float32, max_i w_i (0 where none)
    max_id: np.ndarray  # [H, W] int64, id of the Gaussian holding max_weight (-1 where none)
    feature: np.ndarray | None = None  # [H, W, F] float32, sum_i w_i f_i


@dataclass
class RenderResult:
    rgb: np.ndarray  # [H, W, 3] float32, colour over the background
    alpha: np.ndarray  # [H, W] float32, 1 - transmittance
    depth: np.ndarray  # [H, W] float32, expected depth sum w z / alpha (0 where alpha == 0)
    max_id: np.ndarray  # [H, W] int64, -1 where no Gaussian contributes
    max_weight: np.ndarray  # [H, W] float32
    feature: np.ndarray | None = None  # [H, W, F] float32, sum_i w_i f_i (not normalised)

    @staticmethod
    def from_partial(p: RenderPartial, background=(0.0, 0.0, 0.0)) -> "RenderResult":
        """Finish a partial over ``background``. With a black background the colour array is the partial's
        own (no copy: the partial is consumed); each other output is one float32 pass over the image."""
        alpha = np.subtract(np.float32(1.0), p.transmittance, dtype=np.float32)
        bg = np.asarray(background, np.float32)
        if bg.any():
            rgb = p.color + p.transmittance[..., None].astype(np.float32) * bg
        else:
            rgb = p.color
        depth = np.zeros_like(alpha)
        np.divide(p.depth, alpha, out=depth, where=alpha > 0, dtype=np.float32)
        return RenderResult(rgb.astype(np.float32, copy=False), alpha, depth, p.max_id, p.max_weight, p.feature)
