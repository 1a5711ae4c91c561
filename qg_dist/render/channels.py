"""Per-Gaussian 0/1 channels blended by a render pass like colour, and the masks they give.

A *channel spec* says, for any rows of a scene (their input vertex ids and, when the scene has them, their
instance labels), the value of each channel: ``spec.rows(ids, labels) -> [rows, S] float32``. A render pass
that carries the channels blends them like colour (feature f_i per Gaussian, sum_i w_i f_i per pixel), and
``coverage_mask`` turns each blended channel into the pixels where the channel's Gaussians hold at least
half of the pixel's accumulated blend weight: the occlusion-aware mask of the set (DESIGN.md, Metrics).

- ``LabelSets``: one channel per set of instance labels (the annotations segmenter's label render);
- ``IdSets``: one channel per set of Gaussian ids (the 2D IoU of ground-truth and retrieved sets).

``spec.dense(n, labels)`` is ``rows`` for a whole in-memory scene in vertex order.

Specs are small, frozen and picklable: a tile actor evaluates a spec on its own tile's rows, so the
channels ride along with the image render through the tiles instead of a second pass over the scene.
A pass carries at most ``CHANNELS_PER_PASS`` channels (memory ~4 bytes per channel per pixel per partial);
a longer spec is rendered in ``chunks``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

CHANNELS_PER_PASS = 32  # channels blended by one render pass


def coverage_mask(weight_in: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Pixels where a Gaussian set holds >= half of the accumulated blend weight (and some weight at all)."""
    return (weight_in > 0) & (weight_in >= 0.5 * alpha - 1e-7)


def coverage_masks(feature: np.ndarray | None, alpha: np.ndarray, n: int) -> np.ndarray:
    """[n, H, W] bool: ``coverage_mask`` of each of the ``n`` blended channels ``feature`` [H, W, n]
    (None: nothing was drawn, every mask empty). One pass over the pixels for all channels (numba, both
    cores), bit for bit ``coverage_masks_reference``: a channel of [H, W, n] read on its own is a strided
    view, and 32 of them cost ~3.5 ms each at 960x540, a third of a resident service's warm-up."""
    if feature is None:
        return np.zeros((n,) + alpha.shape, bool)
    if (feature.dtype == np.float32 and alpha.dtype == np.float32 and feature.ndim == 3
            and feature.shape[2] == n and feature.shape[:2] == alpha.shape):
        out = np.empty((n,) + alpha.shape, bool)
        _coverage(np.ascontiguousarray(feature), np.ascontiguousarray(alpha), out)
        return out
    return coverage_masks_reference(feature, alpha, n)


def coverage_masks_reference(feature: np.ndarray, alpha: np.ndarray, n: int) -> np.ndarray:
    """``coverage_masks`` channel by channel in numpy: the reference."""
    return np.stack([coverage_mask(feature[..., c], alpha) for c in range(n)])


@nb.njit(parallel=True, cache=True, nogil=True)
def _coverage(feature, alpha, out):  # float32 [H, W, n], [H, W] -> out bool [n, H, W]
    h, w, n = feature.shape
    half = np.float32(0.5)
    eps = np.float32(1e-7)  # what numpy makes of 0.5 * alpha - 1e-7 for float32 alpha: float32 throughout
    for y in nb.prange(h):
        for x in range(w):
            t = half * alpha[y, x] - eps
            for c in range(n):
                v = feature[y, x, c]
                out[c, y, x] = (v > 0) and (v >= t)


@dataclass(frozen=True)
class LabelSets:
    """One channel per set of instance labels: 1 for the Gaussians carrying one of the set's labels."""

    sets: tuple[tuple[int, ...], ...]
    needs_labels = True  # rows() reads the rows' instance labels

    @property
    def n(self) -> int:
        return len(self.sets)

    def rows(self, ids: np.ndarray, labels: np.ndarray | None) -> np.ndarray:
        if labels is None:
            raise ValueError("label channels need the scene's labels")
        out = np.zeros((len(labels), len(self.sets)), np.float32)
        for c, s in enumerate(self.sets):
            out[np.isin(labels, np.asarray(s, np.int32)), c] = 1.0
        return out

    def dense(self, n: int, labels: np.ndarray | None) -> np.ndarray:
        """``rows`` of a whole scene of ``n`` Gaussians in vertex order: [n, S]."""
        return self.rows(np.arange(n, dtype=np.int64), labels)

    def chunks(self, k: int = CHANNELS_PER_PASS) -> list["LabelSets"]:
        return [LabelSets(self.sets[i:i + k]) for i in range(0, len(self.sets), k)]


@dataclass(frozen=True)
class IdSets:
    """One channel per set of Gaussian ids (sorted int64 arrays): 1 for the Gaussians in the set."""

    sets: tuple[np.ndarray, ...]
    needs_labels = False

    def __hash__(self) -> int:
        return hash(tuple(s.tobytes() for s in self.sets))

    def __eq__(self, other) -> bool:
        return (isinstance(other, IdSets) and len(other.sets) == len(self.sets)
                and all(np.array_equal(a, b) for a, b in zip(self.sets, other.sets)))

    @property
    def n(self) -> int:
        return len(self.sets)

    def rows(self, ids: np.ndarray, labels: np.ndarray | None) -> np.ndarray:
        ids = np.asarray(ids, np.int64)
        return np.stack([np.isin(ids, s) for s in self.sets], axis=1).astype(np.float32)

    def dense(self, n: int, labels: np.ndarray | None) -> np.ndarray:
        """``rows`` of a whole scene of ``n`` Gaussians in vertex order: [n, S] (O(n S + sum |set|))."""
        out = np.zeros((n, len(self.sets)), np.float32)
        for c, s in enumerate(self.sets):
            out[s, c] = 1.0
        return out

    def chunks(self, k: int = CHANNELS_PER_PASS) -> list["IdSets"]:
        return [IdSets(self.sets[i:i + k]) for i in range(0, len(self.sets), k)]


ChannelSpec = LabelSets | IdSets
