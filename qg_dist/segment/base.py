"""The segmenter protocol.

A segmenter turns views and a text query into one binary mask per view:

    segmenter.segment(views: Sequence[SegView], text: str) -> list[SegResult]

``SegView`` carries the rendered image and the camera (segmenters that work from ground truth, like
``annotations``, need the camera; image-based ones only look at ``image``). Masks are bool [H, W] with the
view's resolution; a segmenter that finds nothing returns an all-False mask (``score`` None or 0), never an
error. Every implementation is run through tests/test_segment_contract.py.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from qg_dist.cameras.model import Camera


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


def normalise_text(text: str) -> str:
    """Case- and spacing-insensitive form of a query."""
    return " ".join(text.casefold().split())
