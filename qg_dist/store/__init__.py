"""The tile store: a scene cut by a kd-tree into tiles of at most K Gaussians, in zarr v3.

    import_scene(SCENE, "city.zarr", max_per_tile=K)   # streaming, atomic, resumable (writer.py)
    store = open_store("city.zarr")                    # index + tree; store.load_tile(i) (reader.py)
    front_to_back(store.tree, cam.center)              # visibility order of the tiles (order.py)

Layout and contracts: schema.py and storage/SCHEMA.md.
"""

from qg_dist.store.kdtree import KdTree, build_kdtree
from qg_dist.store.order import camera_order, front_to_back
from qg_dist.store.reader import TileStore, is_tile_store, open_store
from qg_dist.store.tile import Tile, TileIndex, split_scene
from qg_dist.store.writer import ImportResult, import_scene

__all__ = [
    "KdTree", "build_kdtree", "camera_order", "front_to_back", "TileStore", "is_tile_store", "open_store",
    "Tile", "TileIndex", "split_scene", "ImportResult", "import_scene",
]
