"""PNG output and contact sheets (what people look at)."""

from __future__ import annotations

import math
import os

import numpy as np
from PIL import Image, ImageDraw

from qg_dist.util.atomic import atomic_path


def to_uint8(rgb: np.ndarray) -> np.ndarray:  # [H, W, 3] float in [0, 1] -> uint8
    return (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def save_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write an [H, W, 3] float (0..1) or uint8 image, or an [H, W] bool/uint8 mask, atomically."""
    arr = image
    if arr.dtype == bool:
        arr = arr.astype(np.uint8) * 255
    elif arr.dtype != np.uint8:
        arr = to_uint8(arr)
    with atomic_path(path, suffix=".png") as tmp:
        # zlib level 1: a 512x1024 preview encodes in 0.06 s instead of 0.29 s (level 6) for 26% more bytes
        Image.fromarray(arr).save(tmp, format="PNG", compress_level=1)


def contact_sheet(images: list[np.ndarray], labels: list[str], *, thumb: int = 256, cols: int | None = None) -> np.ndarray:
    """Tile uint8/float images into one [H, W, 3] uint8 sheet, each thumbnail captioned."""
    if not images:
        raise ValueError("no images for a contact sheet")
    cols = cols or min(len(images), max(1, math.ceil(math.sqrt(len(images)))))
    rows = math.ceil(len(images) / cols)
    cap = 14
    cell_h = max(1, max(min(thumb, round(thumb * im.shape[0] / im.shape[1])) for im in images))
    sheet = Image.new("RGB", (cols * thumb, rows * (cell_h + cap)), (32, 32, 32))
    draw = ImageDraw.Draw(sheet)
    for k, (img, label) in enumerate(zip(images, labels)):
        arr = img if img.dtype == np.uint8 else to_uint8(img)
        im = Image.fromarray(arr)
        im.thumbnail((thumb, cell_h))
        x, y = (k % cols) * thumb, (k // cols) * (cell_h + cap)
        sheet.paste(im, (x + (thumb - im.width) // 2, y + cap))
        draw.text((x + 3, y + 1), label[:40], fill=(230, 230, 230))
    return np.asarray(sheet)
