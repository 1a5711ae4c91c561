"""``annotations``: ground-truth masks for labelled scenes — what a perfect 2D segmenter would see.

The query matches the instances whose ``text`` equals it (case and spacing ignored), else every instance
whose ``category`` equals it. A view's mask holds the pixels where the matched instances carry at least
half of the pixel's accumulated blend weight: the coverage mask of a 0/1 label channel blended like colour
(qg_dist.render.channels). Degradations (qg_dist/segment/degrade.py) are applied after, seeded.

The segmenter holds no scene: it is a ``ChannelSegmenter`` (segment/base.py). The query run asks it for the
label channels of a batch (``channels``), the executor blends them in the image render of each view (on
the tile actors for a store on Ray) and hands the masks back (``accept``). Used on its own, it renders what
it is missing through ``render_masks(camera, spec) -> [S, H, W] bool`` (``source_masks(source)``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Sequence

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.render.channels import CHANNELS_PER_PASS, LabelSets, coverage_masks
from qg_dist.scene.labels import Instance
from qg_dist.segment.base import SegResult, SegView, normalise_text
from qg_dist.segment.degrade import Degradation
from qg_dist.sources.label_window import paste_masks, spec_window, window_camera

MaskRenderer = Callable[[Camera, LabelSets], np.ndarray]  # (camera, spec) -> [spec.n, H, W] bool


def match_instances(instances: Sequence[Instance], text: str) -> list[int]:
    q = normalise_text(text)
    by_text = [i.id for i in instances if normalise_text(i.text) == q]
    return by_text or [i.id for i in instances if normalise_text(i.category) == q]


def source_masks(source, *, backend: str = "cpu") -> MaskRenderer:
    """A ``MaskRenderer`` rendering label channels through a scene source (labelled), ``CHANNELS_PER_PASS``
    channels per pass, each drawn only in the window its instances can reach."""
    def render_masks(cam: Camera, spec: LabelSets) -> np.ndarray:
        parts = []
        for chunk in spec.chunks(CHANNELS_PER_PASS):
            rect = spec_window(source, chunk, cam)  # only where the instances can be
            masks = None
            if rect is not None:
                r = source.render(window_camera(cam, rect), backend=backend, channels=chunk)
                masks = coverage_masks(r.feature, r.alpha, chunk.n)
            parts.append(paste_masks(masks, rect, cam, chunk.n))
        return np.concatenate(parts)

    return render_masks


class AnnotationSegmenter:
    name = "annotations"

    def __init__(self, instances: Sequence[Instance], *, degradation: Degradation = Degradation(),
                 render_masks: MaskRenderer | None = None):
        self.instances = list(instances)
        self.degradation = degradation
        self.render_masks = render_masks
        self._masks: dict[tuple[str, tuple[int, ...]], tuple[np.ndarray, tuple[int, int]]] = {}  # packed bits

    def _set_of(self, text: str) -> tuple[int, ...]:
        return tuple(sorted(match_instances(self.instances, text)))

    def vocabulary(self) -> list[str]:
        """Every text that matches something: each instance's text and each category (a resident session
        renders the channels of all of them ahead, ``QuerySession.warm``)."""
        return list(dict.fromkeys([i.text for i in self.instances] + [i.category for i in self.instances]))

    # -- ChannelSegmenter ----------------------------------------------------------------------------------

    def channels(self, texts: Sequence[str]) -> LabelSets | None:
        sets = sorted({s for t in texts if (s := self._set_of(t))})
        return LabelSets(tuple(sets)) if sets else None

    def accept(self, view_name: str, spec: LabelSets, masks: np.ndarray) -> None:
        for ids, m in zip(spec.sets, masks):
            self._masks[(view_name, ids)] = (np.packbits(m), m.shape)

    def missing(self, view_name: str, spec: LabelSets) -> LabelSets | None:
        todo = tuple(s for s in spec.sets if (view_name, s) not in self._masks)
        return LabelSets(todo) if todo else None

    # -- Segmenter -----------------------------------------------------------------------------------------

    def clean_mask(self, view: SegView, ids: tuple[int, ...]) -> np.ndarray:
        key = (view.name, ids)
        if key not in self._masks:
            if self.render_masks is None:
                raise RuntimeError(f"no label mask for view {view.name}: the run did not carry its channels")
            spec = LabelSets((ids,))
            self.accept(view.name, spec, self.render_masks(view.camera, spec))
        bits, shape = self._masks[key]
        return np.unpackbits(bits, count=shape[0] * shape[1]).reshape(shape).astype(bool)

    def segment(self, views: Sequence[SegView], text: str) -> list[SegResult]:
        ids = self._set_of(text)
        out = []
        for v in views:
            if not ids:
                out.append(SegResult(np.zeros((v.camera.height, v.camera.width), bool), 0.0))
                continue
            mask = self.degradation.apply(self.clean_mask(v, ids), v.index, normalise_text(text))
            out.append(SegResult(mask, 1.0 if mask.any() else 0.0))
        return out
