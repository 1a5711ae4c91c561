"""Scene sources: one interface (``SceneSource``, base.py) over a scene file in memory and a tile store.

    src = open_source("scene.ply")     # MemorySource      (.ply, compressed .ply, .splat, .spz)
    src = open_source("city.zarr")     # StoreSource       (a folder, a .zarr path, a URL, or a store)
"""

from __future__ import annotations

import os

from qg_dist.scene.io import load_scene
from qg_dist.sources.base import SceneSource
from qg_dist.sources.memory import MemorySource
from qg_dist.sources.store import DEFAULT_CACHE_BYTES, StoreSource
from qg_dist.store.reader import is_tile_store


def looks_like_store(path: str | os.PathLike) -> bool:
    """Whether a SCENE argument names a tile store: a folder, a ``.zarr`` path, a URL, or a store."""
    p = str(path)
    return "://" in p or os.path.isdir(p) or p.rstrip("/").endswith(".zarr") or is_tile_store(p)


def open_source(path: str | os.PathLike, *, cache_bytes: int = DEFAULT_CACHE_BYTES) -> SceneSource:
    """The source a SCENE argument names (one-line QGInputError when it is missing, damaged or neither a
    scene file nor a store). ``cache_bytes``: what a store source keeps between views (tiles, centres)."""
    if looks_like_store(path):
        return StoreSource.open(str(path), cache_bytes=cache_bytes)
    return MemorySource(load_scene(path), str(path))


__all__ = ["DEFAULT_CACHE_BYTES", "MemorySource", "SceneSource", "StoreSource", "looks_like_store", "open_source"]
