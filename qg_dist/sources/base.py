"""The scene a command works on, whatever holds it: the ``SceneSource`` interface.

Every command that takes a SCENE takes a STORE too. Callers never ask which one they hold; they use this
interface, and each kind implements it (``MemorySource``: a scene file loaded whole; ``StoreSource``: a kd
tile store read tile by tile, memory bounded by its cache). One contract test suite runs every kind
(tests/test_sources.py), the way zarr-python runs every store through ``StoreTests``.

    src = open_source("city.zarr")              # or "scene.ply" (qg_dist.sources.open_source)
    len(src)                                    # N Gaussians
    src.positions.take(ids)                     # centres (qg_dist.query.positions.Positions)
    r = src.render(cam, channels=LabelSets(...))  # RenderResult; r.feature holds the blended channels
    src.subset(ids)                             # GaussianScene of rows ``ids`` (an instance's PLY)
    src = src.labelled(None)                    # with its instance labels (or a one-line error saying why not)
    src.ground_truth([(3, 4), (7,)])            # ids carrying each set of labels
    src.tile_store_url()                        # what Ray actors open (an in-memory scene has none)

Ids are always the input scene's vertex order, whatever the tiling.
"""

from __future__ import annotations

from typing import Protocol, Sequence

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.query.positions import Positions
from qg_dist.render.channels import ChannelSpec
from qg_dist.render.types import RenderResult
from qg_dist.scene.model import GaussianScene


class SceneSource(Protocol):
    location: str  # the path or URL the source was opened from
    labels_path: str | None  # the labels file ``labelled`` attached (None: none, or inside a store)
    kind: str  # "scene" or "store": for messages and run.json only, never to branch on

    def __len__(self) -> int: ...

    @property
    def positions(self) -> Positions: ...

    def identity(self) -> str:
        """A digest naming the content (a re-written file or a re-imported store is another scene)."""

    def render(self, cam: Camera, *, backend: str = "cpu", device: str | None = None,
               channels: ChannelSpec | None = None, background=(0.0, 0.0, 0.0),
               stats: dict | None = None, tiles: np.ndarray | None = None, cull: bool = False) -> RenderResult:
        """One view: image, max-weight map and, with ``channels``, the blended channels in ``feature``
        ([H, W, S]; zeros where nothing is drawn). ``stats`` is filled with what the render did when the
        source has something to say (tiles read, culled, where each tile drew). Hints a tiled source uses
        and others ignore: ``tiles``, the only tiles that can draw here; ``cull``, a small window (prepare
        only the rows that reach it)."""

    def subset(self, ids: np.ndarray) -> GaussianScene:
        """The Gaussians ``ids`` (input vertex ids, any order) as a scene, rows in the order of ids."""

    def labelled(self, labels_path: str | None) -> "SceneSource":
        """This source, with its per-Gaussian instance labels available (labels.npy for a scene file: the
        given path, else the file beside the scene; a store carries its own). QGInputError when there are
        none, or when a store is given a labels file."""

    @property
    def labels(self) -> np.ndarray | None:
        """[N] int32 instance labels when held in memory (None for a store: they stay in its tiles)."""

    def label_bounds(self):
        """Per instance label, its Gaussians' centre box and largest scale (qg_dist.scene.label_bounds), or
        None without labels: where a label render can draw at all (qg_dist.sources.label_window)."""

    def ground_truth(self, label_sets: Sequence[Sequence[int]]) -> list[np.ndarray]:
        """Per set of instance labels, the sorted ids of the Gaussians carrying one of them."""

    def visibility(self, cams: Sequence[Camera], *, backend: str = "cpu") -> np.ndarray | None:
        """[N] each Gaussian's blend weight summed over all pixels of ``cams`` (the weighted 3D IoU), or None
        where the source cannot give it (a store: the sort-last path does not produce per-Gaussian sums)."""

    def tile_store_url(self) -> str:
        """The store's URL, what distributed workers open; QGInputError for a source that has none."""

    def report(self) -> dict:
        """What the source did so far (cache hits, tiles read), for run.json."""
