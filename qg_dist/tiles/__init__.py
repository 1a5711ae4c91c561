"""Sort-last rendering of a tiled scene: per-tile partials over their footprints, folded front to back.

    tp = render_tile(tile, cam)                 # TilePartial: rect + partial with global (source) ids
    full = composite([tp0, tp1, ...], H, W)     # front to back (kd order: qg_dist.store.order)
    full = render_store(store, cam)             # both, streaming the store's tiles
"""

from qg_dist.tiles.composite import FrontToBack, TilePartial, composite, empty_partial, over, over_placed, paste
from qg_dist.tiles.tile_render import (
    crop_camera, index_footprint, render_store, render_tile, render_tiled, splat_footprint,
)

__all__ = [
    "FrontToBack", "TilePartial", "composite", "empty_partial", "over", "over_placed", "paste",
    "crop_camera", "index_footprint", "render_store", "render_tile", "render_tiled", "splat_footprint",
]
