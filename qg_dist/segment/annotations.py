"""``annotations``: ground-truth masks for labelled scenes — what a perfect 2D segmenter would see.

The query matches the instances whose ``text`` equals it (case and spacing ignored), else every instance
whose ``category`` equals it. A view's mask holds the pixels where the matched instances carry at least
half of the pixel's accumulated blend weight (an occlusion-aware label render: feature f_i = 1 for matched
Gaussians, blended like colour, compared with alpha). Degradations (qg_dist/segment/degrade.py) are applied
after, seeded.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from qg_dist.scene.labels import Instance
from qg_dist.scene.model import GaussianScene
from qg_dist.segment.base import SegResult, SegView, normalise_text
from qg_dist.segment.degrade import Degradation


def match_instances(instances: Sequence[Instance], text: str) -> list[int]:
    q = normalise_text(text)
    by_text = [i.id for i in instances if normalise_text(i.text) == q]
    return by_text or [i.id for i in instances if normalise_text(i.category) == q]


def coverage_mask(weight_in: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Pixels where a Gaussian set holds >= half of the accumulated blend weight (and some weight at all)."""
    return (weight_in > 0) & (weight_in >= 0.5 * alpha - 1e-7)


def set_weight(scene: GaussianScene, cam, member: np.ndarray, *, backend: str = "cpu") -> tuple[np.ndarray, np.ndarray]:
    """(sum of blend weights of the Gaussians in ``member`` [N] bool, alpha), each [H, W]."""
    from qg_dist.render.api import render_partial

    part = render_partial(scene, cam, backend=backend, features=member.astype(np.float32)[:, None])
    return part.feature[..., 0], 1.0 - part.transmittance


class AnnotationSegmenter:
    name = "annotations"

    def __init__(self, scene: GaussianScene, labels: np.ndarray, instances: Sequence[Instance], *,
                 degradation: Degradation = Degradation(), backend: str = "cpu"):
        if len(labels) != len(scene):
            raise ValueError(f"{len(labels)} labels for {len(scene)} Gaussians")
        self.scene, self.labels, self.instances = scene, np.asarray(labels), list(instances)
        self.degradation, self.backend = degradation, backend
        self._cache: dict[tuple[str, tuple[int, ...]], tuple[np.ndarray, tuple[int, int]]] = {}  # packed bits

    def prepare(self, views: Sequence[SegView], texts: Sequence[str], *, channels_per_pass: int = 32) -> None:
        """Label-render every view once for all the queries of a batch: one blended 0/1 feature channel per
        distinct matched set, ``channels_per_pass`` channels per render. Masks are cached bit-packed."""
        from qg_dist.render.api import render_partial

        sets = sorted({ids for t in texts if (ids := tuple(sorted(match_instances(self.instances, t))))})
        for start in range(0, len(sets), channels_per_pass):
            chunk = sets[start:start + channels_per_pass]
            feats = np.zeros((len(self.scene), len(chunk)), np.float32)
            for c, ids in enumerate(chunk):
                feats[np.isin(self.labels, np.asarray(ids, np.int32)), c] = 1.0
            for v in views:
                part = render_partial(self.scene, v.camera, backend=self.backend, features=feats)
                alpha = 1.0 - part.transmittance
                for c, ids in enumerate(chunk):
                    m = coverage_mask(part.feature[..., c], alpha)
                    self._cache[(v.name, ids)] = (np.packbits(m), m.shape)

    def clean_mask(self, view: SegView, ids: tuple[int, ...]) -> np.ndarray:
        key = (view.name, ids)
        if key not in self._cache:
            member = np.isin(self.labels, np.asarray(ids, np.int32))
            w, alpha = set_weight(self.scene, view.camera, member, backend=self.backend)
            m = coverage_mask(w, alpha)
            self._cache[key] = (np.packbits(m), m.shape)
        bits, shape = self._cache[key]
        return np.unpackbits(bits, count=shape[0] * shape[1]).reshape(shape).astype(bool)

    def segment(self, views: Sequence[SegView], text: str) -> list[SegResult]:
        ids = tuple(sorted(match_instances(self.instances, text)))
        out = []
        for v in views:
            if not ids:
                out.append(SegResult(np.zeros((v.camera.height, v.camera.width), bool), 0.0))
                continue
            mask = self.degradation.apply(self.clean_mask(v, ids), v.index, normalise_text(text))
            out.append(SegResult(mask, 1.0 if mask.any() else 0.0))
        return out
