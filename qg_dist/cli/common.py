"""Arguments and loading shared by subcommands."""

from __future__ import annotations

import argparse

from qg_dist.config import Config, ViewsConfig, apply_overrides, load_config
from qg_dist.errors import QGInputError


def add_config_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="TOML", help="config file (see configs/default.toml); flags override it")


def resolve_config(args: argparse.Namespace, **sections: dict) -> Config:
    """Config from --config, then every flag that was given (None means not given)."""
    cfg = load_config(getattr(args, "config", None))
    given = {sec: {k: v for k, v in vals.items() if v is not None} for sec, vals in sections.items()}
    return apply_overrides(cfg, {s: v for s, v in given.items() if v}, "command line")


def looks_like_store(path: str) -> bool:
    """Whether a SCENE argument names a tile store: a folder, a ``.zarr`` path, a URL, or a store."""
    import os

    from qg_dist.store.reader import is_tile_store

    p = str(path)
    return "://" in p or os.path.isdir(p) or p.rstrip("/").endswith(".zarr") or is_tile_store(p)


def open_scene_or_store(path: str):
    """A GaussianScene for a scene file, a TileStore for a store (one-line QGInputError when the store is
    missing, incomplete, damaged or not a store)."""
    if looks_like_store(path):
        from qg_dist.store.reader import open_store

        return open_store(path)
    from qg_dist.scene.io import load_scene

    return load_scene(path)


def load_views(cameras_path: str | None, scene, views: ViewsConfig):
    """Cameras from an Inria cameras.json, or views generated around the bounds of the scene (or of a
    TileStore: from a strided sample read tile by tile)."""
    if cameras_path:
        from qg_dist.cameras.inria_json import read_cameras_json

        return read_cameras_json(cameras_path)
    from qg_dist.cameras.generate import generate_views

    import numpy as np

    q = views.robust_bounds
    from qg_dist.store.reader import TileStore

    if isinstance(scene, TileStore):
        from qg_dist.query.positions import StorePositions

        sample = np.asarray(StorePositions(scene).sample(200_000), np.float64)
    else:
        step = max(1, len(scene) // 200_000)  # quantiles from a strided sample: bounded cost at any N
        sample = np.asarray(scene.positions[::step], np.float64)
    lo, hi = np.quantile(sample, q, axis=0), np.quantile(sample, 1.0 - q, axis=0)
    try:
        return generate_views(views.kind, lo, hi, views.count, width=views.width, height=views.height,
                              fov_deg=views.fov_deg, up=views.up)
    except ValueError as exc:
        raise QGInputError(None, f"cannot generate views: {exc}") from None
