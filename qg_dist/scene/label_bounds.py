"""Where each labelled instance lies: per instance label, the box of its Gaussians' centres and its largest
linear scale — what a conservative screen footprint of the instance needs (qg_dist.sortlast.footprint,
``labels_footprint``), so that a label render draws only the pixels the instance can reach.

    b = LabelBounds.of_rows(labels, positions, log_scales)   # one scene, or one tile's own rows
    b = LabelBounds.merge([b1, b2, ...])                      # tiles of a store
    lo, hi, s = b.select((3, 7))                              # the rows of labels 3 and 7 that exist

Background (label < 0) is not an instance and has no bounds. Memory: 7 floats per instance.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LabelBounds:
    labels: np.ndarray  # [L] int32, sorted, unique, >= 0
    lo: np.ndarray  # [L, 3] float64: min centre
    hi: np.ndarray  # [L, 3] float64: max centre
    max_scale: np.ndarray  # [L] float64: largest exp(log scale) over the instance's Gaussians and axes

    @classmethod
    def empty(cls) -> "LabelBounds":
        return cls(np.zeros(0, np.int32), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))

    @classmethod
    def of_rows(cls, labels: np.ndarray, positions: np.ndarray, log_scales: np.ndarray) -> "LabelBounds":
        """Bounds of the labelled rows (``labels`` [n], ``positions`` [n, 3], ``log_scales`` [n, 3])."""
        labels = np.asarray(labels).reshape(-1)
        keep = np.flatnonzero(labels >= 0)
        if len(keep) == 0:
            return cls.empty()
        lab = labels[keep]
        order = np.argsort(lab, kind="stable")
        lab = lab[order]
        rows = keep[order]
        starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
        p = np.asarray(positions, np.float64)[rows]
        s = np.asarray(log_scales, np.float64)[rows].max(axis=1)
        return cls(lab[starts].astype(np.int32), np.minimum.reduceat(p, starts, axis=0),
                   np.maximum.reduceat(p, starts, axis=0), np.exp(np.maximum.reduceat(s, starts)))

    @classmethod
    def merge(cls, parts: Sequence["LabelBounds"]) -> "LabelBounds":
        """Bounds of the union of the parts' rows (an instance split across tiles gets the union box)."""
        parts = [p for p in parts if len(p.labels)]
        if not parts:
            return cls.empty()
        lab = np.concatenate([p.labels for p in parts])
        order = np.argsort(lab, kind="stable")
        lab = lab[order]
        starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
        lo = np.concatenate([p.lo for p in parts])[order]
        hi = np.concatenate([p.hi for p in parts])[order]
        s = np.concatenate([p.max_scale for p in parts])[order]
        return cls(lab[starts], np.minimum.reduceat(lo, starts, axis=0), np.maximum.reduceat(hi, starts, axis=0),
                   np.maximum.reduceat(s, starts))

    def select(self, labels: Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lo [k, 3], hi [k, 3], max_scale [k]) of those of ``labels`` that have Gaussians."""
        want = np.asarray(sorted(set(int(x) for x in labels)), np.int64)
        pos = np.searchsorted(self.labels, want)
        ok = pos < len(self.labels)
        ok[ok] = self.labels[pos[ok]] == want[ok]
        pos = pos[ok]
        return self.lo[pos], self.hi[pos], self.max_scale[pos]

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"labels": self.labels, "lo": self.lo, "hi": self.hi, "max_scale": self.max_scale}

    @classmethod
    def from_arrays(cls, z: dict) -> "LabelBounds":
        return cls(np.asarray(z["labels"], np.int32), np.asarray(z["lo"], np.float64),
                   np.asarray(z["hi"], np.float64), np.asarray(z["max_scale"], np.float64))
