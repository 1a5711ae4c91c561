"""Arguments and loading shared by subcommands."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from qg_dist.config import Config, ViewsConfig, apply_overrides, load_config, parse_assignment
from qg_dist.errors import QGInputError


def add_config_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="TOML", help="config file (see configs/default.toml); flags override it")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", dest="set_values",
                   help="set any config field, e.g. --set query.eta=2.0 --set ray.cache_tiles=4 (repeatable)")


def resolve_config(args: argparse.Namespace, **sections: dict) -> Config:
    """Config from --config, then --set assignments, then every flag that was given (None: not given).
    Every value is checked: a bad one is a one-line error naming the field and what it accepts."""
    cfg = load_config(getattr(args, "config", None))
    sets: dict = {}
    for item in getattr(args, "set_values", []) or []:
        sec, key, value = parse_assignment(item)
        sets.setdefault(sec, {})[key] = value
    if sets:
        cfg = apply_overrides(cfg, sets, "--set")
    for sec, vals in sections.items():  # one flag at a time, so that an error names the flag
        for key, value in vals.items():
            if value is not None:
                cfg = apply_overrides(cfg, {sec: {key: value}}, "--" + key.replace("_", "-"))
    return cfg


def beside(scene_path: str, name: str) -> str | None:
    """The file ``name`` next to a scene file or store (labels.npy, instances.json, cameras.json), if any."""
    p = Path(str(scene_path).rstrip("/")).parent / name
    return str(p) if p.is_file() else None


def load_views(cameras_path: str | None, source, views: ViewsConfig):
    """Cameras from an Inria cameras.json, or views generated around the bounds of the source's centres
    (a strided sample: bounded cost at any N, read tile by tile for a store), up along ``views.up`` or,
    when that is [0, 0, 0], the up the scene rests on (qg_dist/cameras/up.py)."""
    if cameras_path:
        from qg_dist.cameras.inria_json import read_cameras_json

        return read_cameras_json(cameras_path)
    from qg_dist.cameras.generate import generate_views
    from qg_dist.cameras.up import world_up

    q = views.robust_bounds
    sample = np.asarray(source.positions.sample(200_000), np.float64)
    lo, hi = np.quantile(sample, q, axis=0), np.quantile(sample, 1.0 - q, axis=0)
    try:
        up, _ = world_up(views.up, points=sample)
        return generate_views(views.kind, lo, hi, views.count, width=views.width, height=views.height,
                              fov_deg=views.fov_deg, up=up)
    except ValueError as exc:
        raise QGInputError(None, f"cannot generate views: {exc}") from None


def views_up(views: ViewsConfig, cams, source) -> tuple[list[float], str]:
    """(world up, where it came from: config, cameras or scene) of a job's views, for run.json and for
    views made beside the query views (contact sheets)."""
    from qg_dist.cameras.up import world_up

    try:
        pts = None if cams or any(views.up) else np.asarray(source.positions.sample(200_000), np.float64)
        up, how = world_up(views.up, cams=cams, points=pts)
    except ValueError as exc:
        raise QGInputError(None, f"cannot tell the up direction: {exc}") from None
    return [float(x) for x in up], how


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def non_negative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not np.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v
