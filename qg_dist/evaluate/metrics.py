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

from qg_dist.segment.annotations import coverage_mask


@dataclass
class PixelCounts:
    intersection: int = 0
    union: int = 0

    @property
    def iou(self) -> float:
        return self.intersection / self.union if self.union else float("nan")


def iou_2d(scene, cams, pairs: list[tuple[np.ndarray, np.ndarray]], *, backend: str = "cpu",
           channels_per_pass: int = 16, progress: bool = False) -> list[PixelCounts]:
    """Occlusion-aware 2D IoU of (ground truth ids, predicted ids) pairs over the cameras ``cams``.

    Sets are rendered as blended 0/1 features, ``channels_per_pass`` at a time (memory [N, channels]); on a
    TileStore through its tiles (sort-last, each tile's channels from its rows' source ids)."""
    from qg_dist.render.api import render_partial
    from qg_dist.store.reader import TileStore

    out = [PixelCounts() for _ in pairs]
    sets = [np.asarray(s, np.int64) for pair in pairs for s in pair]
    store = isinstance(scene, TileStore)
    for start in range(0, len(sets), channels_per_pass):
        chunk = sets[start:start + channels_per_pass]
        if not store:
            feats = np.zeros((len(scene), len(chunk)), np.float32)
            for c, ids in enumerate(chunk):
                feats[ids, c] = 1.0
        for cam in tqdm(cams, desc="eval views", unit="view", disable=not progress):
            if store:
                from qg_dist.tiles.tile_render import render_store

                part = render_store(scene, cam, backend=backend, features=lambda tile: tile_set_features(tile, chunk))
                if part.feature is None:
                    part.feature = np.zeros(part.transmittance.shape + (len(chunk),), np.float32)
            else:
                part = render_partial(scene, cam, backend=backend, features=feats)
            alpha = 1.0 - part.transmittance
            masks = [coverage_mask(part.feature[..., c], alpha) for c in range(len(chunk))]
            for c in range(0, len(chunk), 2):
                k = (start + c) // 2
                gt, pr = masks[c], masks[c + 1]
                out[k].intersection += int((gt & pr).sum())
                out[k].union += int((gt | pr).sum())
    return out


def tile_set_features(tile, sets: list[np.ndarray]) -> np.ndarray:
    """[n_own + n_ghosts, len(sets)] float32: 1 where the tile's row (own, then ghosts) is in the set."""
    src = tile.source_index if tile.ghost_index is None else np.concatenate([tile.source_index, tile.ghost_index])
    return np.stack([np.isin(src, s) for s in sets], axis=1).astype(np.float32)


def iou_3d(gt: np.ndarray, pred: np.ndarray, weights: np.ndarray | None = None) -> float:
    """IoU of two id sets; with ``weights`` [N], each id counts its weight."""
    gt, pred = np.unique(gt), np.unique(pred)
    inter = np.intersect1d(gt, pred, assume_unique=True)
    union = np.union1d(gt, pred)
    if weights is None:
        return len(inter) / len(union) if len(union) else float("nan")
    u = float(weights[union].sum())
    return float(weights[inter].sum()) / u if u > 0 else float("nan")


def visibility_weights(scene, cams, *, backend: str = "cpu", progress: bool = False) -> np.ndarray:
    """[N] float64: each Gaussian's blend weight summed over all pixels of all ``cams``."""
    from qg_dist.render.api import gaussian_weight_sums

    total = np.zeros(len(scene), np.float64)
    for cam in tqdm(cams, desc="visibility", unit="view", disable=not progress):
        total += gaussian_weight_sums(scene, cam, backend=backend)
    return total
