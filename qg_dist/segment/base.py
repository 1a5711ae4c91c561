"""The segmenter protocol, and the optional one for segmenters whose masks a render pass can carry.

A segmenter turns views and a text query into one binary mask per view:

    segmenter.segment(views: Sequence[SegView], text: str) -> list[SegResult]

``SegView`` carries the rendered image and the camera (segmenters that work from ground truth, like
``annotations``, need the camera; image-based ones only look at ``image``). Masks are bool [H, W] with the
view's resolution; a segmenter that finds nothing returns an all-False mask (``score`` None or 0), never an
error. Every implementation is run through tests/test_segment_contract.py.

``ChannelSegmenter`` is what a segmenter also implements when its masks are coverage masks of channels a
render can blend (the annotations segmenter: one 0/1 channel per matched set of instance labels). The query
run then asks it which channels a batch of queries needs (``channels``), has the executor carry them in the
image render of each view (on the tile actors, for a store on Ray), and hands the masks back (``accept``)
before calling ``segment``: no second render pass, no driver-side render of every tile.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence, runtime_checkable

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.render.channels import ChannelSpec


@dataclass
class SegView:
    name: str  # img_name of the view
    image: np.ndarray  # [H, W, 3] float32 in [0, 1]
    camera: Camera
    index: int = 0  # position of the view in the camera list


@dataclass
class SegResult:
    mask: np.ndarray  # [H, W] bool
    score: float | None = None  # confidence of the detection, when the segmenter has one


class Segmenter(Protocol):
    name: str

    def segment(self, views: Sequence[SegView], text: str) -> list[SegResult]: ...


@runtime_checkable
class ChannelSegmenter(Protocol):
    """A segmenter whose masks can ride along with the image render (see the module docstring)."""

    def channels(self, texts: Sequence[str]) -> ChannelSpec | None:
        """The channels the queries ``texts`` need (None: none)."""

    def accept(self, view_name: str, spec: ChannelSpec, masks: np.ndarray) -> None:
        """The coverage masks [spec.n, H, W] bool of ``spec``'s channels in view ``view_name``."""

    def missing(self, view_name: str, spec: ChannelSpec) -> ChannelSpec | None:
        """The part of ``spec`` not accepted yet for ``view_name`` (None: nothing to render)."""


@runtime_checkable
class Vocabulary(Protocol):
    """A segmenter that can list every text it matches (the annotations segmenter: each instance's text and
    each category), so a resident session renders the channels of all of them ahead."""

    def vocabulary(self) -> list[str]:
        """Every text a query may name."""


def vocabulary_of(segmenter) -> list[str]:
    """The texts ``segmenter`` can match; [] for one without a fixed vocabulary (an open-vocabulary model)."""
    return list(segmenter.vocabulary()) if isinstance(segmenter, Vocabulary) else []


def channels_of(segmenter, texts: Sequence[str]) -> ChannelSpec | None:
    """The channels ``segmenter`` wants carried by the render for ``texts``; None for a plain segmenter."""
    return segmenter.channels(texts) if isinstance(segmenter, ChannelSegmenter) else None


def normalise_text(text: str) -> str:
    """Case- and spacing-insensitive form of a query."""
    return " ".join(text.casefold().split())
