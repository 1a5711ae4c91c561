"""The segmenter a config names, built from the inputs it reads (one builder per segmenter, no branches).

    seg = make_segmenter(cfg, source, SegmenterInputs(instances="instances.json"))
    seg_key = segmenter_key(cfg, inputs, source)      # its identity in the run cache
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from qg_dist.config import Config
from qg_dist.errors import QGInputError
from qg_dist.run.cache import segmenter_identity


@dataclass(frozen=True)
class SegmenterInputs:
    """Files a segmenter may read (None: not given)."""

    labels: str | None = None  # annotations: labels.npy of a scene file (a store carries its own)
    instances: str | None = None  # annotations: instances.json
    masks_dir: str | None = None  # masks: folder of <img_name>.png
    models_dir: str | None = None  # grounded-sam: transformers models folder (or $QG_MODELS_DIR)


def _annotations(cfg: Config, source, inputs: SegmenterInputs):
    from qg_dist.scene.labels import read_instances
    from qg_dist.segment.annotations import AnnotationSegmenter, source_masks
    from qg_dist.segment.degrade import Degradation

    if not inputs.instances:
        raise QGInputError(None, "--segmenter annotations needs --instances I.json (or instances.json beside "
                                 "the scene)")
    source.labelled(inputs.labels)
    _, instances = read_instances(inputs.instances)
    s = cfg.segment
    deg = Degradation(s.mask_dilate, s.mask_erode, s.mask_drop, s.mask_blobs, s.mask_seed)
    return AnnotationSegmenter(instances, degradation=deg, render_masks=source_masks(source, backend=cfg.render.backend))


def _masks(cfg: Config, source, inputs: SegmenterInputs):
    from qg_dist.segment.masks import MaskFolderSegmenter

    if not inputs.masks_dir:
        raise QGInputError(None, "--segmenter masks needs --masks DIR (one <img_name>.png per view)")
    return MaskFolderSegmenter(inputs.masks_dir)


def _grounded_sam(cfg: Config, source, inputs: SegmenterInputs):
    from qg_dist.segment.grounded_sam import GroundedSamSegmenter

    s = cfg.segment
    return GroundedSamSegmenter(inputs.models_dir, box_threshold=s.box_threshold, text_threshold=s.text_threshold,
                                device=cfg.render.device)


BUILDERS = {"annotations": _annotations, "masks": _masks, "grounded-sam": _grounded_sam}


def make_segmenter(cfg: Config, source, inputs: SegmenterInputs):
    """The ``cfg.segment.segmenter`` segmenter (a QGInputError when an input it needs is missing)."""
    return BUILDERS[cfg.segment.segmenter](cfg, source, inputs)


def segmenter_key(cfg: Config, inputs: SegmenterInputs, source) -> str:
    """The segmenter's identity in the run cache: its settings and the files it reads (after
    ``make_segmenter``, so that the labels file the source attached counts)."""
    return segmenter_identity(cfg.segment, labels=source.labels_path, instances=inputs.instances,
                              masks_dir=inputs.masks_dir,
                              models_dir=inputs.models_dir or os.environ.get("QG_MODELS_DIR"))
