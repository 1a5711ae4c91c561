"""Every tunable, as dataclasses with one docstring and one constraint per field.

Precedence: dataclass defaults < a ``configs/default.toml`` style file given with ``--config`` < flags
(``--set SECTION.KEY=VALUE`` reaches any field). ``configs/default.toml`` mirrors these defaults exactly
(a test checks it); presets per regime (``configs/city.toml``, ``configs/indoor.toml``) override a few.

Constraints are data next to each field (``choices``, an interval ``ge``/``gt``/``le``/``lt``, the
default's type) and are checked whenever a config is loaded or overridden: a bad value or an unknown key
is one ``QGInputError`` naming the file (or "command line"), the field and what is allowed, before any
work starts (``qg`` exits 2).
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass, field
from typing import Any

from qg_dist.errors import QGInputError


def _f(default, doc: str, *, choices: tuple | None = None, ge=None, gt=None, le=None, lt=None):
    rules = {k: v for k, v in (("choices", choices), ("ge", ge), ("gt", gt), ("le", le), ("lt", lt)) if v is not None}
    return field(default=default, metadata={"doc": doc, **rules})


@dataclass
class RenderConfig:
    """How views are rasterized."""

    backend: str = _f("cpu", "rasterizer backend: cpu (numba, default), torch (CPU or CUDA), reference (slow, float64)",
                      choices=("cpu", "torch", "reference"))
    device: str = _f("cpu", "torch device for the torch backend: cpu, cuda or cuda:N", choices=("cpu", "cuda", "cuda:N"))
    background: tuple[float, float, float] = _f((0.0, 0.0, 0.0), "RGB background colour in [0, 1]", ge=0.0, le=1.0)
    format: str = _f("png", "qg render output: png (image) or npz (rgb, alpha, depth, max_id, max_weight)",
                     choices=("png", "npz"))

    def check(self) -> str | None:
        if self.device != "cpu" and self.backend != "torch":
            return f"render.device = {self.device!r} needs render.backend = \"torch\" (got {self.backend!r})"
        return None


@dataclass
class ViewsConfig:
    """Generated views, used when a scene comes without cameras.json."""

    kind: str = _f("orbit", "orbit, aerial (grid of oblique aerial views) or street (street-level ring)",
                   choices=("orbit", "aerial", "street"))
    count: int = _f(24, "number of generated views", ge=1)
    width: int = _f(512, "image width in pixels", ge=8, le=16384)
    height: int = _f(512, "image height in pixels", ge=8, le=16384)
    fov_deg: float = _f(60.0, "horizontal field of view in degrees", gt=0.0, lt=180.0)
    up: tuple[float, float, float] = _f((0.0, 0.0, 0.0), "world up of generated views: [0, 0, 0] estimates it (from the cameras when given, else from the scene: qg_dist/cameras/up.py); any other vector is used as it is (COLMAP/Inria captures: often [0, -1, 0])")
    robust_bounds: float = _f(0.01, "generated views frame the centres' [q, 1 - q] quantile box (ignores floaters)",
                              ge=0.0, lt=0.5)



@dataclass
class QueryConfig:
    """Retrieval: lifting, temporal fusion, clustering, completion (qg query / qg batch)."""

    holdout_every: int = _f(8, "cameras with index % holdout_every == 0 are held out for evaluation (0: none)", ge=0)
    views: int = _f(0, "query views used (evenly spaced among the non-held-out cameras); 0 = all of them", ge=0)
    purity: float = _f(0.5, "drop candidates winning less than this share of their pixels inside the masks (0: off)",
                       ge=0.0, le=1.0)
    boundary_band: int = _f(-1, "pixels just outside a mask that count as no evidence against a Gaussian (-1: auto, max(2, long side / 160); 0: none)",
                            ge=-1)
    fusion: bool = _f(True, "temporal fusion across views (false: union of the lifted sets)")
    eta: float = _f(1.5, "fusion threshold tau_t = eta * median mean-distance of the view's candidates", gt=0.0)
    reject_cap: float = _f(0.5, "fusion never rejects more than this share of a view's candidates", ge=0.0, le=1.0)
    fusion_seed: str = _f("support", "the view fusion starts from: the one with the most Gaussians another view also lifts (support) or the first (first, the paper)",
                          choices=("support", "first"))
    fusion_touching: bool = _f(True, "fusion also keeps every candidate within about a voxel edge of what it has fused, however far from its mean")
    multi_fusion: bool = _f(False, "--multi (a category query): temporal fusion too (false: the union of the lifted sets). Fusion measures each candidate against the mean distance to the one object fused so far; a category's instances lie all over the scene, so that test can only reject the instances far from the others, and the clustering separates the instances and drops the outliers")
    max_voxels: int = _f(4096, "voxels of the mean-distance estimator (error bound shrinks as it grows)", ge=8)
    consistency: float = _f(0.5, "keep the clustered instance's Gaussians (and completion's additions) whose centres project into the masks, grown by the band, in at least this share of the views that show the instance (0: off)",
                            ge=0.0, le=1.0)
    occlusion_votes: str = _f("few-views", "consistency: a view casts no out vote on a Gaussian it does not show where what it shows at that pixel lies in front of it (masks cover what a view shows: a wall behind the buildings across the street is not outside the building's mask there): judged on what completion adds to an instance few views show (few-views: the box hull's, completion_few_views), to every instance (all), or off",
                               choices=("few-views", "all", "off"))
    occlusion_margin: float = _f(0.01, "occlusion_votes: in front means nearer the camera by more than this share of the Gaussian's depth",
                                 ge=0.0, le=0.5)
    cluster: str = _f("multi-stage", "multi-stage (the method), hdbscan (single-pass ablation) or none",
                      choices=("multi-stage", "hdbscan", "none"))
    phase1_select: str = _f("views", "phase 1 keeps the largest cluster among those lifted by enough views (views) or the largest (size, the paper)",
                            choices=("views", "size"))
    view_quorum: float = _f(0.5, "views: a cluster competes when lifted by >= this share of the best-seen cluster's views",
                            ge=0.0, le=1.0)
    visible_support: bool = _f(True, "views: a (sub-)cluster lifted in >= (1 + view_quorum) / 2 of the views it is visible in (and in >= 2) is supported however few views see it (a thin part), and phase 1's cluster also takes the supported clusters within eps of it (a part DBSCAN cut off at a joint of non-core points: a lamp's pole under its head)")
    peer_join: bool = _f(True, "views: phase 1's cluster also takes, however far, every cluster that competed with it (lifted by >= view_quorum times the best-seen cluster's views) and is lifted in >= (1 + view_quorum) / 2 of the views it is visible in (and in >= 2), and holds >= min_sub_fraction of its points: an object whose joint no view sees (a lamp's head over a pole hidden by a canopy, a floor lamp's shade over its stand)")
    mask_join: bool = _f(False, "views: phase 1's join also takes a supported cluster however far it is when the views that lift both put it in one connected component of their masks with the chosen cluster (a lamp's head and base, the pole between winning no pixel; off: it also takes what a segmenter leaks into in every view, a guitar's stand)")
    hull_join: bool = _f(False, "views: phase 1's join also takes a supported cluster however far it is when it lies inside the masks of the views that show the chosen cluster (mask consistency >= 0.5 for (1 + view_quorum) / 2 of its points with evidence): a building's side that other views lift")
    knn_k: int = _f(8, "k of the k-NN distance that adapts the DBSCAN eps to the point density", ge=1)
    eps_quantile: float = _f(0.9, "phase 1: eps = this quantile of the k-NN distances", gt=0.0, le=1.0)
    min_samples: int = _f(9, "phase 1 and 2 DBSCAN min_samples (knn_k + 1: a point whose k-NN distance is <= eps is core)", ge=1)
    phase2_select: str = _f("supported", "phases 2 and 3 drop the sub-clusters lifted by too few views (supported) or keep the tightest sub-cluster, then the largest (tightest, the paper)",
                            choices=("supported", "tightest"))
    split_factor: float = _f(0.5, "phase 2 splits C1 with eps = split_factor * eps1", gt=0.0, le=1.0)
    min_sub_fraction: float = _f(0.1, "phase 2 (tightest): candidates hold at least this share of C1; peer_join: a peer holds at least this share of phase 1's cluster", ge=0.0, le=1.0)
    strict_quantile: float = _f(0.85, "phase 3: eps = this quantile of the k-NN distances inside C2", gt=0.0, le=1.0)
    strict_min_samples: int = _f(9, "phase 3 DBSCAN min_samples", ge=1)
    hdbscan_min_cluster_size: int = _f(20, "min_cluster_size of the HDBSCAN ablation", ge=2)
    completion: bool = _f(True, "add Gaussians inside the instance's closed voxel hull that no view argues against")
    completion_hull: str = _f("auto", "completion region: voxel (closed, dilated voxel hull), convex (convex hull, grown by the dilation), box (the oriented bounding box, grown by the dilation) or auto (box when at most completion_few_views views show the instance: a shell seen from one side; else convex)",
                              choices=("voxel", "convex", "box", "auto"))
    completion_few_views: int = _f(4, "completion_hull auto: an instance shown by at most this many views gets the box", ge=0)
    completion_support: bool = _f(True, "completion_hull box: also the column under the instance down to the ground it rests on (an object seen from above lifts its top only)")
    completion_ground_cut: bool = _f(True, "completion_support: the box keeps nothing at or under the ground the column ends on (a box around a facade seen down to its foot takes in the street and the ground inside the walls)")
    completion_column_doublings: int = _f(3, "completion_support: how many times the column may search twice as deep again below 3 core extents while it holds something all the way down (a street lamp's head stands 3.5 of its extents up, a tower's roof more; 0: 3 extents); it holds something there when at least 8 of its Gaussians and 1% of them lie in the lowest quarter of the search (a stray Gaussian below the street does not count). A column searched deeper ends on the densest of its lowest height bins and keeps only what joins the instance through its own spacing (a van parked under a lamp's arm stands apart from the pole)", ge=0, le=8)
    completion_column_widen: float = _f(0.5, "a column searched deeper: its footprint is also grown on each side by this share of its narrower side, at most 4 of the core's point spacings (a lamp's pole stands half outside its head's footprint; what touches a tower's wall is not the tower's); what joins the instance decides", ge=0.0, le=4.0)
    completion_under: bool = _f(True, "completion_hull convex or voxel: also what no view showed under the instance's own surface and above its lowest point (a canopy's underside: views from the side and above never show it)")
    completion_resolution: int = _f(96, "voxels along the instance's longest side for the completion hull", ge=2, le=1024)
    completion_dilate: int = _f(1, "voxels the hull is grown by (thin parts, second surface layers)", ge=0)
    multi_support: bool = _f(True, "--multi: phases 2-3 of each instance drop only the parts the views do not support, as a single query's (false: the tightest sub-cluster, then the largest: SelectTightest keeps one piece of a pole)")
    multi_parts: bool = _f(False, "--multi with multi_support: phase 1 also returns every smaller cluster lifted in >= (1 + view_quorum) / 2 of the views it is visible in (and in >= 2), joined to the large cluster it touches or whose box holds it, else on its own (a bollard, the 30th car; off: measured, it also returns the loose pieces of canopies, bench/category.py)")
    multi_min_size: int = _f(30, "--multi: smallest phase-1 cluster returned as an instance whatever the views (Gaussians)", ge=1)
    multi_min_fraction: float = _f(0.02, "--multi: smallest phase-1 cluster returned whatever the views, as a share of the fused set", ge=0.0, le=1.0)


@dataclass
class SegmentConfig:
    """2D segmenters and mask degradations."""

    segmenter: str = _f("annotations", "annotations (ground truth of labelled scenes), masks (PNG folder), grounded-sam, or none (no text queries: qg serve answers clicks only)",
                        choices=("annotations", "masks", "grounded-sam", "none"))
    mask_model: str = _f("none", "annotations: none (the true masks) or sam (each true mask replaced by the SAM mask of its box: a perfect detector, a real segmenter; needs --sam-model)",
                         choices=("none", "sam"))
    mask_dilate: int = _f(0, "annotations: dilate every mask by this many pixels", ge=0)
    mask_erode: int = _f(0, "annotations: erode every mask by this many pixels", ge=0)
    mask_drop: float = _f(0.0, "annotations: probability of losing a view's mask", ge=0.0, le=1.0)
    mask_blobs: int = _f(0, "annotations: spurious blobs added per view", ge=0)
    mask_seed: int = _f(0, "annotations: seed of the degradations", ge=0)
    box_threshold: float = _f(0.3, "grounded-sam: Grounding DINO box score threshold", ge=0.0, le=1.0)
    text_threshold: float = _f(0.25, "grounded-sam: Grounding DINO text threshold", ge=0.0, le=1.0)


@dataclass
class SelectConfig:
    """Click to select (qg select, qg serve): the clicked view's SAM mask lifted to a seed, prompted into the other views."""

    views: int = _f(12, "most query views SAM is prompted in besides the clicked one (those where the seed shows most, spread around it; 0: every view that sees it)", ge=0)
    rounds: int = _f(2, "propagation rounds: each later one prompts the views not yet masked from the seed grown by the masks so far", ge=1, le=4)
    points: int = _f(4, "positive points per prompted view, spread over the pixels the seed wins there", ge=1, le=16)
    negatives: int = _f(2, "negative points per prompted view, on what the clicked view left outside its mask", ge=0, le=16)
    min_pixels: int = _f(24, "a view is prompted only where the seed shows on at least this many pixels", ge=1)
    min_iou: float = _f(0.7, "a view's mask is kept only when SAM's predicted IoU reaches this", ge=0.0, le=1.0)
    min_recall: float = _f(0.6, "... and it covers at least this share of the pixels the seed shows on", ge=0.0, le=1.0)
    max_negative: float = _f(0.15, "... and at most this share of it lies on what the clicked view left outside", ge=0.0, le=1.0)
    max_swallow: float = _f(0.5, "... and it covers at most this share of those pixels away from the seed", ge=0.0, le=1.0)
    max_growth: float = _f(4.0, "... and its area is at most this many times the box around the pixels the seed shows on", gt=0.0)
    near: float = _f(0.08, "where the seed's own pixels are too few: a visible Gaussian within this share of the seed's extent of a seed Gaussian counts as the seed's (its far side seen through)", ge=0.0, le=1.0)
    support: int = _f(2, "a Gaussian joins the grown seed when this many kept masks lift it", ge=1)


@dataclass
class RunConfig:
    """How a query job runs: where views are rendered and what it keeps between views."""

    executor: str = _f("local", "local (in-process) or ray (tile actors on a Ray cluster; the scene must be a tile store)",
                       choices=("local", "ray"))
    view_batch: int = _f(8, "views rendered, segmented and persisted together: the unit of resume", ge=1)
    tile_cache_mb: float = _f(256.0, "STORE: most MB kept between views (loaded tiles, their centres and labels; 0: none)",
                              ge=0.0)


@dataclass
class RayConfig:
    """Ray executor: what each tile actor, compositor and reducer task declares, and when reducers go to Ray."""

    actors: int = _f(0, "tile actors to start (0: as many as the cluster's free CPUs hold beside one compositor)", ge=0)
    num_cpus: float = _f(1.0, "CPUs per tile actor (held for the actor's lifetime)", gt=0.0)
    num_gpus: float = _f(0.25, "GPUs per tile actor, declared only when the cluster has a GPU", ge=0.0)
    cache_tiles: int = _f(2, "loaded tiles kept per actor (LRU); 1 tile is read once per view batch anyway", ge=1)
    compositor_cpus: float = _f(1.0, "CPUs per compositor task (one task folds one view)", gt=0.0)
    max_restarts: int = _f(3, "actor restarts after a crash (fault tolerance)", ge=0)
    max_task_retries: int = _f(3, "retries of a render call on a restarted actor (calls are pure)", ge=0)
    max_in_flight: int = _f(0, "render calls and compositor tasks pending at once (0: twice the actors)", ge=0)
    reduce_min_queries: int = _f(4, "batches of at least this many queries reduce on Ray tasks (fewer: in the driver, no task start-up)", ge=1)
    reducer_cache_mb: float = _f(256.0, "centres each reducer task keeps (MB), what it declares beside its base", gt=0.0)


@dataclass
class Config:
    render: RenderConfig = field(default_factory=RenderConfig)
    views: ViewsConfig = field(default_factory=ViewsConfig)
    query: QueryConfig = field(default_factory=QueryConfig)
    segment: SegmentConfig = field(default_factory=SegmentConfig)
    select: SelectConfig = field(default_factory=SelectConfig)
    run: RunConfig = field(default_factory=RunConfig)
    ray: RayConfig = field(default_factory=RayConfig)


# -- checking ------------------------------------------------------------------------------------------

def allowed(f: dataclasses.Field) -> str:
    """What a field accepts, in words (for errors and docs)."""
    m, d = f.metadata, f.default
    kind = ("true or false" if isinstance(d, bool) else "an integer" if isinstance(d, int)
            else "a number" if isinstance(d, float) else f"a list of {len(d)} numbers" if isinstance(d, tuple)
            else "a string")
    if "choices" in m:
        return "one of " + ", ".join(f'"{c}"' for c in m["choices"])
    bounds = [f"{op} {m[k]}" for k, op in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")) if k in m]
    return kind + (" " + " and ".join(bounds) if bounds else "")


def _choice_ok(value: str, choices: tuple) -> bool:
    for c in choices:
        if c.endswith(":N") and value.startswith(c[:-1]) and value[len(c) - 1:].isdigit():
            return True
    return value in choices


def _number_ok(v: float, m: dict) -> bool:
    return (math.isfinite(v) and ("ge" not in m or v >= m["ge"]) and ("gt" not in m or v > m["gt"])
            and ("le" not in m or v <= m["le"]) and ("lt" not in m or v < m["lt"]))


def check_value(f: dataclasses.Field, value: Any) -> Any:
    """``value`` coerced to the field's type (int -> float, list -> tuple), or ValueError when it is not
    allowed."""
    d, m = f.default, f.metadata
    if isinstance(d, bool):
        ok = isinstance(value, bool)
    elif isinstance(d, int):
        ok = isinstance(value, int) and not isinstance(value, bool) and _number_ok(value, m)
    elif isinstance(d, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and _number_ok(float(value), m)
        value = float(value) if ok else value
    elif isinstance(d, tuple):
        ok = (isinstance(value, (list, tuple)) and len(value) == len(d)
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) and _number_ok(float(v), m) for v in value))
        value = tuple(float(v) for v in value) if ok else value
    else:
        ok = isinstance(value, str) and ("choices" not in m or _choice_ok(value, m["choices"]))
    if not ok:
        raise ValueError(f"expected {allowed(f)}")
    return value


def validate(cfg: Config, source: str) -> Config:
    """Check every field and each section's own rules; QGInputError naming ``source`` at the first problem."""
    for sec in dataclasses.fields(cfg):
        obj = getattr(cfg, sec.name)
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            try:
                check_value(f, v)
            except ValueError as exc:
                raise QGInputError(source, f"{sec.name}.{f.name} = {v!r}: {exc}") from None
        check = getattr(obj, "check", None)
        problem = check() if check is not None else None
        if problem:
            raise QGInputError(source, problem)
    return cfg


def apply_overrides(cfg: Config, data: dict, source: str) -> Config:
    """A copy of ``cfg`` with ``{section: {field: value}}`` applied and checked; unknown keys are errors."""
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
            try:
                setattr(obj, key, check_value(names[key], value))
            except ValueError as exc:
                raise QGInputError(source, f"{sec}.{key} = {value!r}: {exc}") from None
    return validate(cfg, source)


def parse_assignment(text: str) -> tuple[str, str, Any]:
    """``SECTION.KEY=VALUE`` (VALUE in TOML syntax; a bare word is a string) -> (section, key, value)."""
    name, sep, raw = text.partition("=")
    sec, dot, key = name.strip().partition(".")
    if not sep or not dot or not sec or not key:
        raise QGInputError("command line", f"--set {text!r}: expected SECTION.KEY=VALUE, e.g. query.eta=2.0")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return sec, key, value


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
    """TOML text of a config, with each field's docstring and what it accepts as a comment."""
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
            out.append(f"# {f.metadata['doc']} ({allowed(f)})")
            out.append(f"{f.name} = {text}")
        out.append("")
    return "\n".join(out)
