"""Every tunable, as dataclasses with one docstring per field.

Precedence: dataclass defaults < ``configs/default.toml`` style file given with ``--config`` < CLI flags.
``configs/default.toml`` mirrors these defaults exactly (a test checks it); presets per regime
(``configs/city.toml``, ``configs/indoor.toml``) override a few fields.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass, field
from typing import Any

from qg_dist.errors import QGInputError


def _f(default, doc: str, **kw):
    return field(default=default, metadata={"doc": doc, **kw})


@dataclass
class RenderConfig:
    """How views are rasterized."""

    backend: str = _f("cpu", "rasterizer backend: cpu (numba, default), torch (CPU or CUDA), reference (slow, float64)")
    device: str = _f("cpu", "torch device for the torch backend: cpu or cuda")
    background: tuple[float, float, float] = _f((0.0, 0.0, 0.0), "RGB background colour in [0, 1]")
    format: str = _f("png", "qg render output: png (image) or npz (rgb, alpha, depth, max_id, max_weight)")


@dataclass
class ViewsConfig:
    """Generated views, used when a scene comes without cameras.json."""

    kind: str = _f("orbit", "orbit, aerial (grid of oblique aerial views) or street (street-level ring)")
    count: int = _f(24, "number of generated views")
    width: int = _f(512, "image width in pixels")
    height: int = _f(512, "image height in pixels")
    fov_deg: float = _f(60.0, "horizontal field of view in degrees")


@dataclass
class SynthConfig:
    """Labelled synthetic scenes (qg synth)."""

    gaussians: int = _f(1_000_000, "number of Gaussians written (exact)")
    seed: int = _f(0, "random seed: the same seed gives byte-identical files")
    sh_degree: int = _f(0, "SH degree of the written scene (0..3)")
    width: int = _f(512, "camera image width")
    height: int = _f(512, "camera image height")


@dataclass
class Config:
    render: RenderConfig = field(default_factory=RenderConfig)
    views: ViewsConfig = field(default_factory=ViewsConfig)
    synth: SynthConfig = field(default_factory=SynthConfig)


def _coerce(path: str, key: str, default: Any, value: Any) -> Any:
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif isinstance(default, tuple):
        ok = isinstance(value, (list, tuple)) and len(value) == len(default)
        value = tuple(float(v) for v in value) if ok else value
    else:
        ok = isinstance(value, type(default))
    if not ok:
        raise QGInputError(path, f"{key} = {value!r}: expected {type(default).__name__} like {default!r}")
    return value


def apply_overrides(cfg: Config, data: dict, source: str) -> Config:
    """Return a copy of ``cfg`` with ``{section: {field: value}}`` applied; unknown keys are errors."""
    cfg = dataclasses.replace(cfg, **{f.name: dataclasses.replace(getattr(cfg, f.name))
                                      for f in dataclasses.fields(cfg)})
    sections = {f.name for f in dataclasses.fields(cfg)}
    for sec, values in data.items():
        if sec not in sections or not isinstance(values, dict):
            raise QGInputError(source, f"unknown config section [{sec}] (known: {', '.join(sorted(sections))})")
        obj = getattr(cfg, sec)
        names = {f.name: f for f in dataclasses.fields(obj)}
        for key, value in values.items():
            if key not in names:
                raise QGInputError(source, f"unknown key {sec}.{key} (known: {', '.join(sorted(names))})")
            setattr(obj, key, _coerce(source, f"{sec}.{key}", names[key].default, value))
    return cfg


def load_config(path: str | os.PathLike | None = None) -> Config:
    cfg = Config()
    if path is None:
        return cfg
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise QGInputError(path, "no such config file") from None
    except tomllib.TOMLDecodeError as exc:
        raise QGInputError(path, f"not valid TOML: {exc}") from None
    return apply_overrides(cfg, data, path)


def config_to_toml(cfg: Config) -> str:
    """TOML text of a config, with each field's docstring as a comment."""
    out = []
    for sec in dataclasses.fields(cfg):
        obj = getattr(cfg, sec.name)
        out.append(f"[{sec.name}]  # {type(obj).__doc__}")
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if isinstance(v, str):
                text = f'"{v}"'
            elif isinstance(v, bool):
                text = "true" if v else "false"
            elif isinstance(v, tuple):
                text = "[" + ", ".join(repr(x) for x in v) + "]"
            else:
                text = repr(v)
            out.append(f"# {f.metadata['doc']}")
            out.append(f"{f.name} = {text}")
        out.append("")
    return "\n".join(out)
