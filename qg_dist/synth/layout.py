"""A synthetic scene before any Gaussian exists: patches, labelled instances, their texts and budgets.

The layout is small (one Python object per patch, tens of thousands at 10^8 Gaussians) and fully decided by
(regime, N, seed); generation then streams Gaussians patch by patch.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from qg_dist.synth.primitives import CLOUD, Material, Patch, cloud, split_patch, volume_box, volume_ellipsoid

# no patch strip holds more Gaussians than this: bounds generation memory whatever N is. Fixed (not a
# tunable) because the random streams are per strip: changing it would change the output.
MAX_STRIP = 1 << 17


# Coarse class of every instance category (``attributes["class"]``), for per-class figures across regimes.
# "thin": pole-like objects (a few Gaussians across, most of their box empty); "furniture": street and room
# furniture; "object": small things on a table or on the ground. A potted plant is a small tree (trunk, crown).
CLASSES = ("building", "vehicle", "tree", "thin", "furniture", "object")
CLASS_OF = {
    # city and street
    "building": "building", "kiosk": "building",
    "car": "vehicle", "bus": "vehicle",
    "tree": "tree",
    "street lamp": "thin", "traffic light": "thin", "pole": "thin", "sign": "thin", "bollard": "thin",
    "bench": "furniture", "fountain": "furniture",
    "statue": "object", "fire hydrant": "object",
    # indoor
    "table": "furniture", "chair": "furniture", "rug": "furniture", "bookshelf": "furniture", "sofa": "furniture",
    "plant": "tree", "floor lamp": "thin",
    "mug": "object", "vase": "object", "bowl": "object", "apple": "object", "fruit": "object", "banana": "object",
    "book": "object", "toy car": "object", "rubber duck": "object", "teddy bear": "object",
    "snowman figurine": "object", "toy block": "object", "ball": "object", "bottle": "object", "candle": "object",
    "teapot": "object", "toy robot": "object", "desk lamp": "object", "cactus": "object",
}


def coarse_class(category: str) -> str:
    """The coarse class (one of ``CLASSES``) of an instance category; unknown categories are an error, so a
    new category cannot ship without one."""
    try:
        return CLASS_OF[category]
    except KeyError:
        raise ValueError(f"no coarse class for category {category!r}: add it to layout.CLASS_OF") from None


@dataclass
class InstanceSpec:
    category: str
    attributes: dict
    candidates: list[str]  # texts from least to most specific; the first unique one is used
    center: tuple  # oriented box for visibility tests: centre [3], full size [3], yaw about z
    size: tuple
    yaw: float = 0.0
    occluder: bool = False  # blocks lines of sight in the visibility test
    aliases: tuple = ()  # other true descriptions, never used as the text (a taxi is also a "yellow car")
    text: str = ""
    id: int = -1
    count: int = 0


@dataclass
class Layout:
    scene: str
    patches: list[Patch] = field(default_factory=list)
    instances: list[InstanceSpec] = field(default_factory=list)
    bounds_min: np.ndarray = None
    bounds_max: np.ndarray = None
    occluders: list = field(default_factory=list)  # (centre, size, yaw, owner label) boxes for visibility
    meta: dict = field(default_factory=dict)  # regime-specific data for camera placement

    def add(self, inst: InstanceSpec | None, patches: list[Patch]) -> int:
        """Register an instance (or background when None) with its patches; returns its label. The instance's
        attributes gain "class" (``coarse_class`` of its category) unless they hold one."""
        label = -1
        if inst is not None:
            inst.attributes.setdefault("class", coarse_class(inst.category))
            label = len(self.instances)
            self.instances.append(inst)
        for p in patches:
            p.label = label
            p.tag = (len(self.patches) * 2654435761) % 1000003
            self.patches.append(p)
        return label

    def occlude(self, label: int, center, size, yaw: float = 0.0) -> None:
        """An opaque box that hides what is behind it in the visibility test (owned by ``label``)."""
        self.occluders.append((tuple(map(float, center)), tuple(map(float, size)), float(yaw), label))

    def add_interior(self, label: int, shape: str, center, size, mat: Material, fraction: float,
                     yaw: float = 0.0) -> None:
        """Gaussians inside an instance's volume, ``fraction`` of its surface budget (trained scenes have
        some)."""
        w = fraction * sum(p.weight for p in self.patches if p.label == label)
        if w <= 0:
            return
        if shape == "box":
            p = volume_box(center, size, yaw, mat, w, label)
        else:
            p = volume_ellipsoid(center, np.asarray(size, np.float64) / 2, mat, w, label)
        p.tag = len(self.patches)
        self.patches.append(p)

    def add_cloud(self, bmin, bmax, mat: Material, fraction: float, size_range) -> None:
        """Background cloud (floaters, haze) taking ``fraction`` of the final budget."""
        p = cloud(bmin, bmax, mat, 0.0, size_range)
        p.extra["fraction"] = fraction
        p.tag = len(self.patches)
        self.patches.append(p)


@dataclass(frozen=True)
class Regime:
    """One kind of synthetic scene (``qg synth KIND``): each regime module exposes one as ``REGIME``."""

    layout: Callable[[int, int], Layout]  # (N, seed) -> layout, budgets not yet resolved
    camera_pool: Callable[[Layout, int, int], list]  # (layout, width, height) -> candidate cameras
    size: tuple[int, int]  # default image width, height
    cameras: Callable[[Layout], int]  # default number of views (k of ``plan_cameras``)


def allocate(weights: np.ndarray, n: int) -> np.ndarray:
    """Integer counts summing exactly to n, proportional to weights (largest remainder, ties by index)."""
    w = np.asarray(weights, np.float64)
    total = w.sum()
    if total <= 0:
        raise ValueError("no weight to allocate")
    exact = w / total * n
    base = np.floor(exact).astype(np.int64)
    rem = int(n - base.sum())
    if rem:
        order = np.lexsort((np.arange(len(w)), -(exact - base)))
        base[order[:rem]] += 1
    return base


CLOUD_REF_N = 1_000_000  # scene size up to which background clouds take their fraction of N


def finalize(layout: Layout, n: int) -> list[tuple[Patch, int]]:
    """Resolve cloud fractions, give every patch its Gaussian count (sum exactly n), drop instances that
    got no Gaussian, number the rest 0..K-1, pick unique texts, and split big patches into strips.

    Returns the work list [(strip, count)] in generation order; the strip's position in the list is its
    random-stream key."""
    surf = [p for p in layout.patches if p.kind != CLOUD]
    wsum = sum(p.weight for p in surf)
    # a cloud's Gaussians keep their opacity at any N, so its optical depth grows with its count: beyond
    # CLOUD_REF_N its count stays that of CLOUD_REF_N (the same haze over the same city, not 10x thicker at
    # 10^7, where a far building held a third of its own pixels' weight). Scenes up to CLOUD_REF_N are
    # unchanged to the byte.
    shrink = min(1.0, CLOUD_REF_N / n) if n > 0 else 1.0
    frac = sum(p.extra.get("fraction", 0.0) for p in layout.patches if p.kind == CLOUD) * shrink
    for p in layout.patches:
        if p.kind == CLOUD:
            p.weight = wsum * (p.extra["fraction"] * shrink) / max(1e-9, 1.0 - frac)
    counts = allocate([p.weight for p in layout.patches], n)
    per_inst = np.zeros(len(layout.instances), np.int64)
    for p, c in zip(layout.patches, counts):
        if p.label >= 0:
            per_inst[p.label] += c
    keep = [i for i in range(len(layout.instances)) if per_inst[i] > 0]
    remap = np.full(len(layout.instances), -1, np.int64)
    remap[keep] = np.arange(len(keep))
    for p in layout.patches:
        if p.label >= 0:
            p.label = int(remap[p.label])
    layout.occluders = [(c, s, y, int(remap[o]) if o >= 0 else -1) for (c, s, y, o) in layout.occluders]
    insts = [layout.instances[i] for i in keep]
    for new, old in enumerate(keep):
        insts[new].id = new
        insts[new].count = int(per_inst[old])
    layout.instances = insts
    assign_texts(insts)
    work: list[tuple[Patch, int]] = []
    for p, c in zip(layout.patches, counts):
        c = int(c)
        if c == 0:
            continue
        k = -(-c // MAX_STRIP)
        if k == 1:
            work.append((p, c))
        else:
            for j, s in enumerate(split_patch(p, k)):
                work.append((s, c // k + (1 if j < c % k else 0)))
    return work


def assign_texts(insts: list[InstanceSpec]) -> None:
    """Give each instance the first of its candidate texts that describes no other instance.

    Every candidate and alias of an instance is a true description of it, so a text is unambiguous exactly
    when no other instance lists it (e.g. "red car" is used only when there is one red vehicle, and a
    medium-sized oak cannot be "oak tree" while a tall one lists "oak tree" too). Instances left without one
    get their most specific candidate with a number."""
    owners: Counter = Counter()
    for inst in insts:
        owners.update(set(inst.candidates) | set(inst.aliases))
    used: set[str] = set()
    todo = []
    for k, inst in enumerate(insts):
        for t in inst.candidates:
            if owners[t] == 1:
                inst.text = t
                used.add(t)
                break
        else:
            todo.append(k)
    seen: Counter = Counter()
    for k in todo:
        base = insts[k].candidates[-1] if insts[k].candidates else insts[k].category
        while True:
            seen[base] += 1
            t = f"{base} (number {seen[base]})"
            if t not in used and owners[t] == 0:
                break
        insts[k].text = t
        used.add(t)


def ordinal(k: int) -> str:
    if 10 <= k % 100 <= 20:
        suf = "th"
    else:
        suf = {1: "st", 2: "nd", 3: "rd"}.get(k % 10, "th")
    return f"{k}{suf}"


def r1(x: float) -> float:
    """Round for attributes (JSON stays short and stable)."""
    return float(round(float(x), 1))


def join(*parts: str) -> str:
    return " ".join(p for p in parts if p)


__all__ = ["CLASSES", "CLASS_OF", "InstanceSpec", "Layout", "Regime", "allocate", "coarse_class", "finalize",
           "assign_texts", "MAX_STRIP", "ordinal", "r1", "join"]
