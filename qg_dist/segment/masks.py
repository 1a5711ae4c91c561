"""``masks``: masks made elsewhere, one PNG per view (any non-zero pixel is in the mask).

Layout: ``DIR/<img_name>.png``, or per query ``DIR/<query-slug>/<img_name>.png`` (for ``qg batch``; the
per-query folder wins when it exists). A view without a mask file contributes no mask (not an error:
masks made for some views only, e.g. where an object shows, are fine whichever views a batch holds); a
folder with no mask PNG at all is an error, and so is a mask whose size differs from its view.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np
from PIL import Image, UnidentifiedImageError

from qg_dist.errors import QGInputError
from qg_dist.segment.base import SegResult, SegView
from qg_dist.util.slug import slugify


def read_mask_png(path: str | os.PathLike, shape: tuple[int, int]) -> np.ndarray:
    try:
        with Image.open(path) as im:
            arr = np.asarray(im)
    except (UnidentifiedImageError, OSError) as exc:
        raise QGInputError(path, f"not a readable image: {exc}") from None
    if arr.ndim == 3:
        arr = arr[..., :3].max(axis=2) if arr.shape[2] >= 3 else arr[..., 0]
    if arr.shape != shape:
        raise QGInputError(path, f"mask is {arr.shape[1]}x{arr.shape[0]}, its view is {shape[1]}x{shape[0]}")
    return arr != 0


class MaskFolderSegmenter:
    name = "masks"

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise QGInputError(self.folder, "mask folder does not exist")

    def _dir_for(self, text: str) -> Path:
        sub = self.folder / slugify(text)
        return sub if sub.is_dir() else self.folder

    def segment(self, views: Sequence[SegView], text: str) -> list[SegResult]:
        d = self._dir_for(text)
        out, found = [], 0
        for v in views:
            shape = (v.camera.height, v.camera.width)
            p = d / f"{v.name}.png"
            if p.is_file():
                m = read_mask_png(p, shape)
                found += 1
                out.append(SegResult(m, 1.0 if m.any() else 0.0))
            else:
                out.append(SegResult(np.zeros(shape, bool), None))
        if views and not found and not any(p.suffix.lower() == ".png" for p in d.iterdir()):
            raise QGInputError(d, f"no mask PNG for any of the {len(views)} query views "
                                  f"(expected e.g. {views[0].name}.png)")
        return out
