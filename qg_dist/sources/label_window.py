"""Label renders drawn only where the instances can be: the window of a view a channel spec needs.

A label channel (``LabelSets``) is zero outside the screen footprint of its instances' Gaussians, so its
coverage mask is empty there, and inside a window the render through a cropped camera gives every pixel
exactly its full-frame value (qg_dist.sortlast.render.crop_camera). A warm annotations query on cached
views therefore renders the union footprint of the instances it names (``labels_footprint`` of the
source's ``label_bounds``), not the whole view, and nothing at all in a view they cannot reach::

    rect = spec_window(source, spec, cam)   # None: every mask empty; the full frame when not known
    cam_w = window_camera(cam, rect)        # the camera to render
    masks = paste_masks(masks_w, rect, cam) # [S, H, W] bool of the full view
    only = tiles_in_window(view.drawn, rect)  # a tile store's render: the tiles that drew there

Specs other than label sets (id sets) and sources without instance bounds get the full frame.
"""

from __future__ import annotations

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.render.channels import ChannelSpec, LabelSets
from qg_dist.sortlast.footprint import labels_footprint
from qg_dist.sortlast.rects import Rect
from qg_dist.sortlast.render import crop_camera


def full_rect(cam: Camera) -> Rect:
    return (0, 0, cam.width, cam.height)


def spec_window(source, spec: ChannelSpec, cam: Camera) -> Rect | None:
    """The rect of ``cam`` outside which every channel of ``spec`` is zero (None: it is zero everywhere)."""
    bounds_of = getattr(source, "label_bounds", None)
    if not isinstance(spec, LabelSets) or bounds_of is None:
        return full_rect(cam)
    bounds = bounds_of()
    if bounds is None:
        return full_rect(cam)
    return labels_footprint(bounds, [x for s in spec.sets for x in s], cam)


def window_camera(cam: Camera, rect: Rect) -> Camera:
    return cam if rect == full_rect(cam) else crop_camera(cam, rect)


def is_small(cam: Camera, rect: Rect | None) -> bool:
    """A window of at most a quarter of the view: worth culling each tile to it (qg_dist.sortlast.cull)
    rather than preparing whole tiles, as a full view does."""
    return rect is not None and (rect[2] - rect[0]) * (rect[3] - rect[1]) * 4 <= cam.width * cam.height


def tiles_in_window(drawn, rect: Rect | None) -> np.ndarray | None:
    """The tiles that drew inside ``rect`` by a view's record ``drawn`` (DrawnBlocks,
    qg_dist.sortlast.drawn_blocks): the only ones that can change a pixel there; None when nothing was
    recorded (then every tile whose index footprint meets the window is read)."""
    if drawn is None or rect is None:
        return None
    return drawn.meeting(rect)


def paste_masks(masks: np.ndarray, rect: Rect | None, cam: Camera, n: int) -> np.ndarray:
    """[n, H, W] bool: the window's masks ``masks`` [n, h, w] placed at ``rect`` (None: all empty)."""
    if rect == full_rect(cam):
        return masks
    out = np.zeros((n, cam.height, cam.width), bool)
    if rect is not None:
        x0, y0, x1, y1 = rect
        out[:, y0:y1, x0:x1] = masks
    return out
