"""A scene file loaded whole: the in-memory ``SceneSource``.

Rendering reuses the CPU rasterizer's activations across views (prepared once, 72 bytes per Gaussian) and
the dense channel array of the last channel spec ([N, S] float32), so a batch pays neither once per view.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np
from tqdm import tqdm

from qg_dist.cameras.model import Camera
from qg_dist.errors import QGInputError
from qg_dist.query.positions import ArrayPositions
from qg_dist.render.api import gaussian_weight_sums, render
from qg_dist.render.channels import ChannelSpec
from qg_dist.render.cpu import prepare
from qg_dist.render.types import RenderResult
from qg_dist.scene.label_bounds import LabelBounds
from qg_dist.scene.labels import read_labels
from qg_dist.scene.model import GaussianScene
from qg_dist.sources.identity import digest, file_identity


class MemorySource:
    kind = "scene"

    def __init__(self, scene: GaussianScene, location: str | os.PathLike = "<memory>", *,
                 labels: np.ndarray | None = None):
        self.scene = scene
        self.location = str(location)
        self._labels = None if labels is None else np.asarray(labels, np.int32)
        self.labels_path: str | None = None  # the labels file attached by ``labelled``
        self._positions = ArrayPositions(scene.positions)
        self._prepared = None
        self._dense: tuple[ChannelSpec, np.ndarray] | None = None
        self._bounds: LabelBounds | None = None

    def __len__(self) -> int:
        return len(self.scene)

    @property
    def positions(self) -> ArrayPositions:
        return self._positions

    def identity(self) -> str:
        return digest("file", file_identity(self.location), len(self.scene))

    def _drawable(self, backend: str):
        if backend != "cpu":
            return self.scene
        if self._prepared is None:
            self._prepared = prepare(self.scene)
        return self._prepared

    def channel_rows(self, channels: ChannelSpec) -> np.ndarray:
        """[N, S] float32: the channels of every Gaussian (the last spec's array is kept)."""
        if self._dense is None or self._dense[0] != channels:
            self._dense = (channels, channels.dense(len(self.scene), self._labels))
        return self._dense[1]

    def render(self, cam: Camera, *, backend: str = "cpu", device: str | None = None,
               channels: ChannelSpec | None = None, background=(0.0, 0.0, 0.0),
               stats: dict | None = None, tiles=None, cull: bool = False) -> RenderResult:
        feats = None if channels is None else self.channel_rows(channels)
        return render(self._drawable(backend), cam, backend=backend, features=feats, background=background,
                      device=device)

    def subset(self, ids: np.ndarray) -> GaussianScene:
        return self.scene.subset(np.asarray(ids, np.int64))

    def labelled(self, labels_path: str | None) -> "MemorySource":
        """This source, with the labels of ``labels_path`` (else labels.npy beside the scene) attached."""
        if labels_path is None:
            beside = Path(self.location).parent / "labels.npy"
            if not beside.is_file():
                raise QGInputError(self.location, "needs instance labels: give --labels L.npy (or put labels.npy "
                                                  "beside the scene)")
            labels_path = str(beside)
        self._labels = read_labels(labels_path, len(self.scene))
        self.labels_path = str(labels_path)
        self._dense = self._bounds = None
        return self

    @property
    def labels(self) -> np.ndarray | None:
        return self._labels

    def label_bounds(self) -> LabelBounds | None:
        """Each instance's centre box and largest scale (None without labels), made once."""
        if self._labels is None:
            return None
        if self._bounds is None:
            self._bounds = LabelBounds.of_rows(self._labels, self.scene.positions, self.scene.scales)
        return self._bounds

    def ground_truth(self, label_sets: Sequence[Sequence[int]]) -> list[np.ndarray]:
        if self._labels is None:
            raise QGInputError(self.location, "needs instance labels (--labels L.npy)")
        return [np.flatnonzero(np.isin(self._labels, np.asarray(list(s), np.int32))) for s in label_sets]

    def visibility(self, cams: Sequence[Camera], *, backend: str = "cpu", progress: bool = False) -> np.ndarray:
        total = np.zeros(len(self.scene), np.float64)
        for cam in tqdm(cams, desc="visibility", unit="view", disable=not progress):
            total += gaussian_weight_sums(self._drawable(backend), cam, backend=backend)
        return total

    def tile_store_url(self) -> str:
        raise QGInputError(self.location, "--executor ray needs a tile store (qg tile SCENE --out STORE.zarr)")

    def report(self) -> dict:
        return {"kind": self.kind, "n_gaussians": len(self.scene)}
