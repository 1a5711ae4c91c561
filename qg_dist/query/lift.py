"""Lift 2D masks to Gaussians through the max-weight map (DESIGN.md, method step 2; the paper's Algorithm 1).

Every mask pixel votes for the Gaussian holding its largest blending weight: P_v = {max_id(p) : M_v(p)}.
``view_votes`` also counts, per Gaussian, the pixels it wins outside the mask — the negative evidence the
recall completion and the vote-purity filter use. Sparse throughout (np.unique on the pixels), so the cost
is O(pixels log pixels) per view whatever the scene size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Votes:
    ids: np.ndarray  # [k] int64 sorted unique Gaussian ids that won any pixel of the view
    inside: np.ndarray  # [k] int64 pixels won inside the mask
    outside: np.ndarray  # [k] int64 pixels won outside the mask


def view_votes(max_id: np.ndarray, mask: np.ndarray) -> Votes:
    """Pixels each Gaussian wins inside and outside the mask in one view."""
    if max_id.shape != mask.shape:
        raise ValueError(f"mask shape {mask.shape} differs from the max-weight map's {max_id.shape}")
    flat, m = max_id.ravel(), mask.ravel()
    valid = flat >= 0
    ids, inv = np.unique(flat[valid], return_inverse=True)
    inside = np.bincount(inv, weights=m[valid], minlength=len(ids)).astype(np.int64)
    total = np.bincount(inv, minlength=len(ids)).astype(np.int64)
    return Votes(ids.astype(np.int64), inside, total - inside)


def merge_votes(parts: list[Votes]) -> Votes:
    """Sum votes over views (sparse)."""
    if not parts:
        return Votes(np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, np.int64))
    ids = np.concatenate([p.ids for p in parts])
    uniq, inv = np.unique(ids, return_inverse=True)
    inside = np.bincount(inv, weights=np.concatenate([p.inside for p in parts]), minlength=len(uniq))
    outside = np.bincount(inv, weights=np.concatenate([p.outside for p in parts]), minlength=len(uniq))
    return Votes(uniq, inside.astype(np.int64), outside.astype(np.int64))
