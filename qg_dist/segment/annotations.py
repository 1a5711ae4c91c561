"""``annotations``: ground-truth masks for labelled scenes — what a perfect 2D segmenter would see.

The query matches the instances whose ``text`` equals it (case and spacing ignored), else every instance
whose ``category`` equals it. A view's mask holds the pixels where the matched instances carry at least
half of the pixel's accumulated blend weight (an occlusion-aware label render: feature f_i = 1 for matched
Gaussians, blended like colour, compared with alpha). Degradations (qg_dist/segment/degrade.py) are applied
after, seeded.
"""

from __future__ import annotations

from dataclasses import dataclass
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

    def _sets(self, texts: Sequence[str]) -> list[tuple[int, ...]]:
        return sorted({ids for t in texts if (ids := tuple(sorted(match_instances(self.instances, t))))})

    def label_sets(self, texts: Sequence[str]) -> "LabelSets | None":
        """The label channels an image render pass should carry for ``texts`` (None: none, or too many to
        fuse): the masks then come from the same pass as the images (``render_features``, ``accept``)."""
        sets = self._sets(texts)
        return LabelSets(tuple(sets)) if 0 < len(sets) <= MAX_FUSED_SETS else None

    def render_features(self, spec: "LabelSets"):
        """What a render pass of this scene takes as ``features`` to carry ``spec``: [N, S] float32."""
        return spec.rows(self.labels)

    def accept(self, view_name: str, feature: np.ndarray, alpha: np.ndarray, spec: "LabelSets") -> None:
        """Masks from a render pass that carried ``spec``'s channels (feature [H, W, S], alpha [H, W])."""
        for c, ids in enumerate(spec.sets):
            m = coverage_mask(feature[..., c], alpha)
            self._cache[(view_name, ids)] = (np.packbits(m), m.shape)

    def _chunk_features(self, chunk):
        return self._set_features(self.labels, chunk)

    def prepare(self, views: Sequence[SegView], texts: Sequence[str], *, channels_per_pass: int = 32) -> None:
        """Label-render every view once for all the queries of a batch: one blended 0/1 feature channel per
        distinct matched set, ``channels_per_pass`` channels per render, only for the (view, set) pairs no
        render pass has delivered yet (``accept``). Masks are cached bit-packed."""
        sets = self._sets(texts)
        for v in views:
            todo = [ids for ids in sets if (v.name, ids) not in self._cache]
            for start in range(0, len(todo), channels_per_pass):
                chunk = todo[start:start + channels_per_pass]
                feature, alpha = self._render_features(v.camera, self._chunk_features(chunk), chunk)
                self.accept(v.name, feature, alpha, LabelSets(tuple(chunk)))

    @staticmethod
    def _set_features(labels: np.ndarray, sets) -> np.ndarray:
        feats = np.zeros((len(labels), len(sets)), np.float32)
        for c, ids in enumerate(sets):
            feats[np.isin(labels, np.asarray(ids, np.int32)), c] = 1.0
        return feats

    def _render_features(self, cam, feats: np.ndarray, sets) -> tuple[np.ndarray, np.ndarray]:
        """(blended features [H, W, C], alpha [H, W]) of the per-Gaussian 0/1 channels ``feats``."""
        from qg_dist.render.api import render_partial

        part = render_partial(self.scene, cam, backend=self.backend, features=feats)
        return part.feature, 1.0 - part.transmittance

    def clean_mask(self, view: SegView, ids: tuple[int, ...]) -> np.ndarray:
        key = (view.name, ids)
        if key not in self._cache:
            feature, alpha = self._render_features(view.camera, self._chunk_features([ids]), [ids])
            m = coverage_mask(feature[..., 0], alpha)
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


MAX_FUSED_SETS = 32  # label channels carried by the render pass itself (more: separate label renders)


def tile_draw_labels(store, tile, memo: dict | None = None) -> np.ndarray:
    """int32 [n_own + n_ghosts]: labels of the rows a tile draws (own, then ghosts); the ghosts' labels are
    looked up from their owners once per tile id in ``memo`` (4 bytes per ghost; kept across reloads)."""
    if tile.ghost_index is None or len(tile.ghost_index) == 0:
        return tile.labels
    memo = {} if memo is None else memo
    g = memo.get(tile.id)
    if g is None:
        from qg_dist.store.gather import gather_labels

        g = memo[tile.id] = gather_labels(store, tile.ghost_index)
    return np.concatenate([tile.labels, g])


@dataclass(frozen=True)
class LabelSets:
    """One 0/1 feature channel per instance set, blended by a render like colour: the label render of the
    annotations segmenter. Picklable, so tile actors compute a tile's channels from the labels it holds
    and the label render rides along with the image render (one pass over the tiles, not two)."""

    sets: tuple[tuple[int, ...], ...]

    def rows(self, labels: np.ndarray) -> np.ndarray:
        return AnnotationSegmenter._set_features(labels, self.sets)

    def of_tile(self, store, tile, memo: dict | None = None) -> np.ndarray:
        return self.rows(tile_draw_labels(store, tile, memo))


class StoreAnnotationSegmenter(AnnotationSegmenter):
    """``annotations`` on a tile store imported with labels: the label render goes through the tiles
    (qg_dist.tiles.render_store with features), each tile's own labels plus its ghosts' labels (looked up
    once per tile from their owners), so the driver never holds all N labels or Gaussians.

    A batch can hand its label sets to the image render (``label_sets`` / ``accept``): the masks then come
    from the same pass over the tiles as the images; ``prepare`` renders only what is still missing."""

    def __init__(self, store, instances: Sequence[Instance], *, degradation: Degradation = Degradation(),
                 backend: str = "cpu", cache=None):
        if not store.has_labels:
            from qg_dist.errors import QGInputError

            raise QGInputError(store.url, "--segmenter annotations on a store needs labels in it "
                                          "(import with qg tile --labels L.npy)")
        self.scene, self.labels, self.instances = store, None, list(instances)
        self.degradation, self.backend, self.tile_cache = degradation, backend, cache
        self._cache = {}
        self._ghost_labels: dict[int, np.ndarray] = {}

    def render_features(self, spec: LabelSets):
        """``features(tile)`` for a render pass through the tiles carrying ``spec`` (ghost labels memoised)."""
        return lambda tile: spec.of_tile(self.scene, tile, self._ghost_labels)

    def _chunk_features(self, chunk):
        return None  # per tile, in _render_features

    def _render_features(self, cam, feats, sets) -> tuple[np.ndarray, np.ndarray]:
        from qg_dist.tiles.tile_render import render_store

        spec = LabelSets(tuple(sets))
        part = render_store(self.scene, cam, backend=self.backend, cache=self.tile_cache,
                            features=lambda tile: spec.of_tile(self.scene, tile, self._ghost_labels))
        feature = part.feature
        if feature is None:  # no tile reached the image
            feature = np.zeros(part.transmittance.shape + (len(sets),), np.float32)
        return feature, 1.0 - part.transmittance
