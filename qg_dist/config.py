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
    up: tuple[float, float, float] = _f((0.0, 0.0, 1.0), "world up of generated views (COLMAP/Inria captures: often [0, -1, 0])")
    robust_bounds: float = _f(0.01, "generated views frame the centres' [q, 1 - q] quantile box (ignores floaters)")


@dataclass
class SynthConfig:
    """Labelled synthetic scenes (qg synth)."""

    gaussians: int = _f(1_000_000, "number of Gaussians written (exact)")
    seed: int = _f(0, "random seed: the same seed gives byte-identical files")
    sh_degree: int = _f(0, "SH degree of the written scene (0..3)")
    width: int = _f(512, "camera image width")
    height: int = _f(512, "camera image height")


@dataclass
class QueryConfig:
    """Retrieval: lifting, temporal fusion, clustering, completion (qg query / qg batch)."""

    holdout_every: int = _f(8, "cameras with index % holdout_every == 0 are held out for evaluation (0: none)")
    views: int = _f(0, "query views used (evenly spaced among the non-held-out cameras); 0 = all of them")
    purity: float = _f(0.5, "drop candidates winning less than this share of their pixels inside the masks (0: off)")
    fusion: bool = _f(True, "temporal fusion across views (false: union of the lifted sets)")
    eta: float = _f(1.5, "fusion threshold tau_t = eta * median mean-distance of the view's candidates")
    reject_cap: float = _f(0.5, "fusion never rejects more than this share of a view's candidates")
    max_voxels: int = _f(4096, "voxels of the mean-distance estimator (error bound shrinks as it grows)")
    cluster: str = _f("multi-stage", "multi-stage (the method), hdbscan (single-pass ablation) or none")
    phase1_select: str = _f("views", "phase 1 keeps the largest cluster among those lifted by enough views (views) or the largest (size, the paper)")
    view_quorum: float = _f(0.5, "views: a cluster competes when lifted by >= this share of the best-seen cluster's views")
    knn_k: int = _f(8, "k of the k-NN distance that adapts the DBSCAN eps to the point density")
    eps_quantile: float = _f(0.9, "phase 1: eps = this quantile of the k-NN distances")
    min_samples: int = _f(9, "phase 1 and 2 DBSCAN min_samples (knn_k + 1: a point whose k-NN distance is <= eps is core)")
    split_factor: float = _f(0.5, "phase 2 splits C1 with eps = split_factor * eps1")
    min_sub_fraction: float = _f(0.1, "phase 2 candidates hold at least this share of C1")
    strict_quantile: float = _f(0.85, "phase 3: eps = this quantile of the k-NN distances inside C2")
    strict_min_samples: int = _f(9, "phase 3 DBSCAN min_samples")
    hdbscan_min_cluster_size: int = _f(20, "min_cluster_size of the HDBSCAN ablation")
    completion: bool = _f(True, "add Gaussians inside the instance's closed voxel hull that no view argues against")
    completion_hull: str = _f("convex", "completion region: voxel (closed, dilated voxel hull) or convex (convex hull, grown by the dilation)")
    completion_resolution: int = _f(96, "voxels along the instance's longest side for the completion hull")
    completion_dilate: int = _f(1, "voxels the hull is grown by (thin parts, second surface layers)")
    multi_min_size: int = _f(30, "--multi: smallest phase-1 cluster returned as an instance (Gaussians)")
    multi_min_fraction: float = _f(0.02, "--multi: smallest phase-1 cluster as a share of the fused set")


@dataclass
class SegmentConfig:
    """2D segmenters and mask degradations."""

    segmenter: str = _f("annotations", "annotations (ground truth of labelled scenes), masks (PNG folder) or grounded-sam")
    mask_dilate: int = _f(0, "annotations: dilate every mask by this many pixels")
    mask_erode: int = _f(0, "annotations: erode every mask by this many pixels")
    mask_drop: float = _f(0.0, "annotations: probability of losing a view's mask")
    mask_blobs: int = _f(0, "annotations: spurious blobs added per view")
    mask_seed: int = _f(0, "annotations: seed of the degradations")
    box_threshold: float = _f(0.3, "grounded-sam: Grounding DINO box score threshold")
    text_threshold: float = _f(0.25, "grounded-sam: Grounding DINO text threshold")


@dataclass
class Config:
    render: RenderConfig = field(default_factory=RenderConfig)
    views: ViewsConfig = field(default_factory=ViewsConfig)
    synth: SynthConfig = field(default_factory=SynthConfig)
    query: QueryConfig = field(default_factory=QueryConfig)
    segment: SegmentConfig = field(default_factory=SegmentConfig)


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
