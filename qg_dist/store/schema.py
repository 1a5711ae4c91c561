"""The tile store's layout (zarr v3), in one place: names, dtypes, fill values, attributes.

Every name here is part of a contract with other zarr readers; ``storage/SCHEMA.md`` documents it for
users. Layout::

    STORE.zarr/
      zarr.json                     root group; attributes["qg_tile_store"] = StoreAttrs (below)
      index/                        the kd-tree and the per-tile index (small arrays, one chunk each)
        kd_axis      [M]    int8    0/1/2: split on x/y/z, 3: split on source index, -1: leaf
        kd_value     [M]    float64 the split value: the left child holds coordinate < value
        kd_left      [M]    int32   child node ids (-1 at leaves)
        kd_right     [M]    int32
        kd_tile      [M]    int32   tile id of a leaf (-1 at inner nodes)
        kd_count     [M]    int64   Gaussians under the node
        kd_cell_lo   [M, 3] float64 the node's cell (the root cell is the bounding box of all centres)
        kd_cell_hi   [M, 3] float64
        tile_count     [T]    int64
        tile_node      [T]    int32   kd node of each tile
        tile_cell_lo   [T, 3] float64 cell bounds (a copy of kd_cell_* at the leaves)
        tile_cell_hi   [T, 3] float64
        tile_centre_lo [T, 3] float64 tight bounds of the centres
        tile_centre_hi [T, 3] float64
        tile_bounds_lo [T, 3] float64 tight bounds of the 3-sigma ellipsoids (exact AABB of each ellipsoid)
        tile_bounds_hi [T, 3] float64
        tile_max_scale [T]    float64 largest linear scale (exp of the log scale) in the tile
        tile_ghost_count     [T]    int64   ghost copies the tile draws (below)
        tile_draw_lo/hi      [T, 3] float64 bounds of every centre the tile draws (own + ghosts)
        tile_draw_max_scale  [T]    float64 largest linear scale the tile draws
        owner        [N]    int32   tile of every input vertex (source order)
        row          [N]    int32   its row inside that tile
      tiles/<id>/                   one group per tile, id = 0 .. T-1 in kd (depth-first, left-first) order
        positions    [n, 3]    float32
        scales       [n, 3]    float32 (log)
        quats        [n, 4]    float32 (wxyz, as stored in the scene)
        opacity      [n]       float32 (logit)
        sh           [n, K, 3] float32 (K = (degree + 1)^2)
        source_index [n]       int64   row of the Gaussian in the input scene; increasing inside a tile
        labels       [n]       int32   optional (``qg tile --labels``)
        normals      [n, 3]    float32 optional (when the input has them)
        extra/<name> [n]       float32 optional (other per-vertex properties of the input)
        shared       [n]       uint8   1: this Gaussian is also drawn, clipped, by other tiles (as a ghost)
        ghosts/                        copies of other tiles' Gaussians that can reach this cell:
          positions, scales, quats, opacity, sh, source_index   (same dtypes; rows by source_index)

Ghosts and ``shared`` serve exact sort-last rendering (qg_dist.sortlast.render); every Gaussian is
*owned* by exactly one tile (the columns above ``shared``).
"""

from __future__ import annotations

import numpy as np

FORMAT = "qg-tile-store"
VERSION = 1
ROOT_ATTR = "qg_tile_store"  # the root group attribute holding the store description
PARTIAL_SUFFIX = ".partial"  # an import writes STORE.zarr.partial/ and renames it when complete

DEFAULT_MAX_PER_TILE = 1_000_000  # ~0.5 GB to render a degree-3 tile with the CPU backend (see Notes)
DEFAULT_CHUNK_ROWS = 1 << 16
INDEX_CHUNK_ROWS = 1 << 18  # owner / row arrays

# per-tile columns: name -> (dtype, fill value). Fill values never occur in valid data (a validated scene
# has finite floats; source_index >= 0; labels >= -1), so a chunk that reads back as fill is detectable.
FLOAT_FILL = float("nan")
INDEX_FILL = -1
LABEL_FILL = int(np.iinfo(np.int32).min)
SHARED_FILL = 255

TILE_COLUMNS: dict[str, tuple[str, object]] = {
    "positions": ("float32", FLOAT_FILL),
    "scales": ("float32", FLOAT_FILL),
    "quats": ("float32", FLOAT_FILL),
    "opacity": ("float32", FLOAT_FILL),
    "sh": ("float32", FLOAT_FILL),
    "source_index": ("int64", INDEX_FILL),
}
OPTIONAL_COLUMNS: dict[str, tuple[str, object]] = {
    "labels": ("int32", LABEL_FILL),
    "normals": ("float32", FLOAT_FILL),
}

KD_ARRAYS = ("kd_axis", "kd_value", "kd_left", "kd_right", "kd_tile", "kd_count", "kd_cell_lo", "kd_cell_hi")
TILE_INDEX_ARRAYS = (
    "tile_count", "tile_node", "tile_cell_lo", "tile_cell_hi", "tile_centre_lo", "tile_centre_hi",
    "tile_bounds_lo", "tile_bounds_hi", "tile_max_scale", "tile_ghost_count", "tile_draw_lo", "tile_draw_hi",
    "tile_draw_max_scale",
)
# optional (labelled stores written since 2026-12-17): per instance label, the box of its centres and its
# largest linear scale (qg_dist.scene.label_bounds); a store without them computes them from its tiles
INSTANCE_ARRAYS = {"instance_label": "labels", "instance_centre_lo": "lo", "instance_centre_hi": "hi",
                   "instance_max_scale": "max_scale"}


def instance_arrays(bounds) -> dict:
    """The index arrays of a LabelBounds."""
    a = bounds.to_arrays()
    return {name: a[field] for name, field in INSTANCE_ARRAYS.items()}


GHOST_COLUMNS = ("positions", "scales", "quats", "opacity", "sh", "source_index")  # tiles/<id>/ghosts/


def tile_group(tile_id: int) -> str:
    return f"tiles/{int(tile_id)}"


def compressors():
    """Standard zarr v3 codecs only (bytes -> blosc -> crc32c): any v3 reader can decode them, and the
    checksum turns a damaged chunk into an error instead of wrong numbers. Blosc with lz4 over
    bit-shuffled values was chosen by measurement (bench/results/store_import.md): it loads a tile ~1.5x
    faster than zstd level 3 (the previous default) at about the same size for SH degree 3 and 15% more
    bytes at degree 0. Stores written with zstd stay readable (the codecs are in each array's metadata)."""
    from zarr.codecs import BloscCodec, Crc32cCodec

    return [BloscCodec(cname="lz4", clevel=5, shuffle="bitshuffle"), Crc32cCodec()]


def row_bytes(sh_coeffs: int, *, labels: bool, normals: bool, n_extra: int) -> int:
    """Bytes one Gaussian takes in a tile (uncompressed)."""
    return 4 * (3 + 3 + 4 + 1 + 3 * sh_coeffs) + 8 + 4 * labels + 12 * normals + 4 * n_extra
