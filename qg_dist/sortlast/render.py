"""Render one tile's partial over its screen footprint, with global ids; render a tiled scene.

The exact sort-last rule for Gaussians that straddle cell walls: a single-pass render blends, at pixel p,
the Gaussians in increasing centre depth z_g. Let X_g(p) be the point on p's ray at view depth z_g. Along
a ray from the camera the cells come in the kd front-to-back order, and X_g(p) moves away from the camera
as z_g grows, so if every Gaussian contributes at p *only in the cell that contains X_g(p)*, each cell's
partial holds a contiguous, depth-ordered run of p's sequence and the front-to-back fold of the partials is
the single-pass render (up to the 1e-4 transmittance stop). Tiles therefore render their own Gaussians plus
*ghost* copies of the neighbours' straddlers (RetinaGS-style assignment to every cell a splat can reach),
and every Gaussian that exists in more than one tile (``clip`` flag) contributes at p only when X_g(p) lies
in the tile's cell (the rasterizers' ``clip`` option; the reference's is the obviously-right one). The
cell is half-open like kd routing (lo <= x < hi), with +-inf on faces that are not walls.

A tile is rendered through a *cropped camera* over its footprint (:mod:`qg_dist.sortlast.footprint`): the
same rays (principal point shifted by the rect's corner) and the full frame's FOV clamp, so each pixel
gets exactly the value the full-frame render of the tile would give it.

    tp = render_tile(tile, cam)                 # TilePartial: rect + partial with global (source) ids
    full = render_store(store, cam)             # every tile a view reaches, folded front to back
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.render.api import render_partial
from qg_dist.render.cpu import render_partial_cpu
from qg_dist.render.types import RenderPartial
from qg_dist.sortlast.composite import FrontToBack, TilePartial
from qg_dist.sortlast.cull import cull_tile
from qg_dist.sortlast.drawn import drawn_tile
from qg_dist.sortlast.drawn_blocks import BlockRecorder
from qg_dist.sortlast.footprint import index_footprints
from qg_dist.sortlast.rects import Rect, intersect_rect
from qg_dist.store.kdtree import KdTree
from qg_dist.store.order import camera_order
from qg_dist.store.tile import Tile, TileIndex, clip_boxes


@dataclass(frozen=True)
class CroppedCamera(Camera):
    """A pixel window of a larger camera: same rays, the FOV clamp of the full frame."""

    clamp_tan_x: float = 0.0  # tan(fov_x / 2) of the full frame
    clamp_tan_y: float = 0.0

    @property
    def tan_fovx(self) -> float:
        return self.clamp_tan_x

    @property
    def tan_fovy(self) -> float:
        return self.clamp_tan_y


def crop_camera(cam: Camera, rect: Rect) -> CroppedCamera:
    x0, y0, x1, y1 = rect
    if not (0 <= x0 < x1 <= cam.width and 0 <= y0 < y1 <= cam.height):
        raise ValueError(f"rect {rect} is not a non-empty window of the {cam.width}x{cam.height} image")
    return CroppedCamera(
        cam.name, x1 - x0, y1 - y0, cam.fx, cam.fy, cam.R, cam.t, cam.ppx - x0, cam.ppy - y0, cam.id,
        clamp_tan_x=cam.tan_fovx, clamp_tan_y=cam.tan_fovy,
    )


def _drawn_features(tile: Tile, features: np.ndarray, order: np.ndarray | None) -> np.ndarray:
    """Per drawn row, the channels given per own row [n, F] (ghost rows then get zeros) or per own row then
    ghost row [n + g, F]."""
    f = np.asarray(features, np.float32)
    if f.shape[0] == len(tile) + len(tile.ghosts) and len(tile.ghosts):
        f = f.reshape(f.shape[0], -1)
    else:
        f = f.reshape(len(tile), -1)
        f = np.concatenate([f, np.zeros((len(tile.ghosts), f.shape[1]), np.float32)])
    return f if order is None else f[order]


def render_tile(tile: Tile, cam: Camera, *, backend: str = "cpu", features: np.ndarray | None = None,
                rect: Rect | None = None, device: str | None = None) -> TilePartial | None:
    """The partial of ``tile`` over its footprint (within ``rect`` when given), max ids = source ids;
    None when nothing of the tile can reach the image.

    A tile with ghost information (``Tile.has_ghost_info``) is drawn exactly (own Gaussians and ghosts,
    shared ones clipped to the cell; the CPU rasterizer, whatever ``backend``) unless it has neither ghosts
    nor shared Gaussians; otherwise with ``render_partial``. ``features`` [n, F] per own row (ghost rows
    get zeros), or [n + g, F]: own rows then ghost rows (``tile.ghost_index`` order). What the tile draws
    is prepared once per loaded tile (qg_dist.sortlast.drawn) and reused by every view (for a small window,
    ``window_tile`` first: only the rows that reach it are prepared)."""
    d = drawn_tile(tile)
    fp = d.footprint(cam)
    if rect is not None:
        fp = intersect_rect(fp, rect)
    if fp is None:
        return None
    sub = crop_camera(cam, fp)
    if d.clip.any():
        feats = None if features is None else _drawn_features(tile, features, d.order)
        p = render_partial_cpu(d.prepared, sub, features=feats, ids=d.ids, clip=d.clip, box_lo=tile.clip_lo,
                               box_hi=tile.clip_hi)
    else:
        scene = d.prepared if backend == "cpu" else d.scene
        p = render_partial(scene, sub, backend=backend, features=features, ids=d.ids, device=device)
    return TilePartial(tile.id, fp, p)


def window_tile(tile: Tile, cam: Camera) -> Tile | None:
    """What to draw of ``tile`` in a small window ``cam``: the tile itself when it is prepared already (its
    memo serves every view), else only its rows that can reach the window (qg_dist.sortlast.cull; the same
    pixels), None when none can."""
    if tile.drawn is not None:
        return tile
    return cull_tile(tile, cam)


def tiles_reaching(index: TileIndex, boxes: tuple[np.ndarray, np.ndarray], cam: Camera,
                   only: np.ndarray | None = None) -> np.ndarray:
    """bool [T]: the tiles whose index footprint meets the view (the others are never read for it), and
    with ``only`` (tile ids known to be all that can draw here, e.g. from a recorded ``drawn``) among those.
    ``boxes``: the tiles' clip boxes (``clip_boxes(tree)``, once per store)."""
    reach = index_footprints(index, boxes[0], boxes[1], cam)[:, 0] >= 0
    if only is not None:
        keep = np.zeros_like(reach)
        keep[np.asarray(only, np.int64)] = True
        reach &= keep
    return reach


def render_tiled(tree: KdTree, index: TileIndex, load: Callable[[int], Tile], cam: Camera, *,
                 backend: str = "cpu", features: Callable[[Tile], np.ndarray] | None = None,
                 order: np.ndarray | None = None, stats: dict | None = None, device: str | None = None,
                 boxes: tuple[np.ndarray, np.ndarray] | None = None, only: np.ndarray | None = None,
                 cull: bool = False) -> RenderPartial:
    """Render a tiled scene one tile at a time (memory: one tile + one frame), folded front to back.

    ``load(tile_id) -> Tile`` (``TileStore.load_tile``, or a dict's ``__getitem__``); ``order`` overrides
    the kd order (for tests); ``stats`` is filled with tiles rendered / skipped, pixels rendered and
    ``drawn`` (where each tile drew: qg_dist.sortlast.drawn_blocks.DrawnBlocks); ``boxes``: the tiles' clip
    boxes when the caller keeps them (else computed); ``only``: tile ids, the only ones read (the others
    are known to draw nothing in this view, e.g. from a recorded ``drawn``); ``cull``: ``cam`` is a small
    window (``window_tile``)."""
    order = camera_order(tree, cam) if order is None else np.asarray(order)
    reach = tiles_reaching(index, boxes if boxes is not None else clip_boxes(tree), cam, only)
    acc = FrontToBack(cam.height, cam.width)
    drawn = BlockRecorder(cam.height, cam.width)
    n_index_skip = n_splat_skip = pixels = 0
    for t in order:
        t = int(t)
        if not reach[t]:
            n_index_skip += 1
            continue
        tile = load(t)
        if cull:
            tile = window_tile(tile, cam)
        tp = None if tile is None else render_tile(tile, cam, backend=backend, device=device,
                                                   features=None if features is None else features(tile))
        if tp is None:
            n_splat_skip += 1
            continue
        pixels += (tp.rect[2] - tp.rect[0]) * (tp.rect[3] - tp.rect[1])
        drawn.add(tp)
        acc.add(tp)
    if stats is not None:
        stats.update(tiles=len(order), rendered=len(order) - n_index_skip - n_splat_skip,
                     skipped_by_index=n_index_skip, skipped_by_splats=n_splat_skip, pixels_rendered=pixels,
                     pixels_per_view=cam.width * cam.height, drawn=drawn.result())
    return acc.result()


def render_store(store, cam: Camera, *, backend: str = "cpu",
                 features: Callable[[Tile], np.ndarray] | None = None, stats: dict | None = None,
                 device: str | None = None, cache=None, only: np.ndarray | None = None,
                 cull: bool = False) -> RenderPartial:
    """``render_tiled`` over a :class:`~qg_dist.store.reader.TileStore`, streaming its tiles (through
    ``cache``, a :class:`~qg_dist.sortlast.cache.TileCache`, when given)."""
    load = store.load_tile if cache is None else cache.load
    return render_tiled(store.tree, store.index, load, cam, backend=backend, features=features,
                        stats=stats, device=device, boxes=store.clip_boxes, only=only, cull=cull)
