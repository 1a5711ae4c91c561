"""Retrieval metrics (DESIGN.md, Metrics).

- 2D IoU (primary): in a held-out view a pixel belongs to a Gaussian set S when S holds at least half of the
  pixel's accumulated blend weight; the IoU of the ground-truth and predicted pixel sets, with intersections
  and unions summed over all held-out views.
- 3D IoU over id sets, plain and weighted by each Gaussian's total blend weight over all views (so
  never-visible interior Gaussians don't count).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from qg_dist.render.channels import IdSets, coverage_masks


@dataclass
class PixelCounts:
    intersection: int = 0
    union: int = 0

    @property
    def iou(self) -> float:
        return self.intersection / self.union if self.union else float("nan")


def iou_2d(source, cams, pairs: list[tuple[np.ndarray, np.ndarray]], *, backend: str = "cpu",
           channels_per_pass: int = 16, progress: bool = False) -> list[PixelCounts]:
    """Occlusion-aware 2D IoU of (ground truth ids, predicted ids) pairs over the cameras ``cams``, on a
    scene source: each set rendered as a blended 0/1 channel (``IdSets``), ``channels_per_pass`` at a time
    (on a store through its tiles, each tile's channels from the source ids of the rows it draws)."""
    out = [PixelCounts() for _ in pairs]
    sets = [np.asarray(s, np.int64) for pair in pairs for s in pair]
    for start in range(0, len(sets), channels_per_pass):
        spec = IdSets(tuple(sets[start:start + channels_per_pass]))
        for cam in tqdm(cams, desc="eval views", unit="view", disable=not progress):
            r = source.render(cam, backend=backend, channels=spec)
            masks = coverage_masks(r.feature, r.alpha, spec.n)
            for c in range(0, spec.n, 2):
                k = (start + c) // 2
                gt, pr = masks[c], masks[c + 1]
                out[k].intersection += int((gt & pr).sum())
                out[k].union += int((gt | pr).sum())
    return out


def iou_3d(gt: np.ndarray, pred: np.ndarray, weights: np.ndarray | None = None) -> float:
    """IoU of two id sets; with ``weights`` [N], each id counts its weight."""
    gt, pred = np.unique(gt), np.unique(pred)
    inter = np.intersect1d(gt, pred, assume_unique=True)
    union = np.union1d(gt, pred)
    if weights is None:
        return len(inter) / len(union) if len(union) else float("nan")
    u = float(weights[union].sum())
    return float(weights[inter].sum()) / u if u > 0 else float("nan")
