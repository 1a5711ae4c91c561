"""Sort-last rendering of a tiled scene: per-tile partials over their footprints, folded front to back.

    tp = render_tile(tile, cam)                 # TilePartial: rect + partial with global (source) ids
    full = composite([tp0, tp1, ...], H, W)     # front to back (kd order: qg_dist.store.order)
    full = render_store(store, cam)             # both, streaming the store's tiles

Modules: ``rects`` (pixel rects), ``footprint`` (where a tile can draw, from the index or its rows),
``drawn`` (what a loaded tile draws, prepared once), ``render`` (cropped tile renders, the clip rule, the
fold over a store), ``composite`` (the associative front-to-back fold), ``cache`` (loaded tiles kept).
"""

from qg_dist.sortlast.composite import FrontToBack, TilePartial, composite, empty_partial, over, over_placed, paste
from qg_dist.sortlast.footprint import index_footprint, splat_footprint
from qg_dist.sortlast.render import crop_camera, render_store, render_tile, render_tiled

__all__ = [
    "FrontToBack", "TilePartial", "composite", "empty_partial", "over", "over_placed", "paste",
    "crop_camera", "index_footprint", "render_store", "render_tile", "render_tiled", "splat_footprint",
]
