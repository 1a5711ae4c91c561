"""From one click to a mask in every view that sees the object (the algorithm of qg select).

1. **Click.** SAM masks the clicked view from the user's points (1 positive, 0 negative) and box: M_0.
2. **Seed.** ``lift_seed``: the Gaussians M_0 lifts through the view's max-weight map (shrunk by the
   boundary band, purity 1/2); of those, ``seed_core``: the largest part of their centres linked at the
   reducer's phase-1 eps (what a gap separates from it goes: a few Gaussians behind a thin object, a
   floater), S. **Negatives**: the Gaussians of a ring just outside M_0 and under the
   negative clicks, less S: what the user's view says the object is not.
3. **Prompt the other views.** In each query view the seed's *shown* pixels (``shown_pixels``: those S
   wins; where they are fewer than ``min_pixels``, also those inside its projected footprint whose visible
   Gaussian is within ``near`` of S: its far side seen through). Views where it still shows on fewer than
   ``min_pixels`` are skipped (the seed is not visible there). Of the rest, at most ``views`` are prompted: the ones it shows most in, picked greedily at least
   20 degrees apart around the seed first. A prompt is ``points`` positive points spread over the shown
   pixels (farthest-point sampling) and ``negatives`` negative points on the negatives' pixels away from
   them; no box (a partial seed must not clip the object).
4. **Judge each mask on its own** (``judge``). A view's mask M is kept when SAM's predicted IoU >=
   ``min_iou``, M covers >= ``min_recall`` of the shown pixels (it is about the seed), at most
   ``max_negative`` of M lies on the negatives' pixels and M covers at most ``max_swallow`` of the
   negatives' pixels away from the seed (it did not swallow the stand), and M is at most ``max_growth``
   times the box around the shown pixels (not the whole frame). A mask failing any test is dropped: the
   view adds no evidence, for or against. Every view is prompted from the seed, never from another view's mask, so
   a wrong mask cannot carry over into the next view.
5. **Grow** (``rounds``). The seed becomes the core of S plus the Gaussians that at least ``support``
   kept masks lift (agreement of independent views, so one wrong mask cannot add its Gaussians alone); views not kept yet
   are prompted again from it, within what is left of the ``views`` budget.

The kept masks then go through the same lifting, fusion, clustering and completion as a text query's
(``QuerySession.masks_query``): the reducer's purity filter and multi-view clustering are the last
defence against a mask that passed every test and is still wrong.

Cost: one SAM decoder run per prompted view (~0.09 s on 2 cores at any view size), plus per query view
O(pixels) for the seed lookup (a dense id table) and O(footprint log seed) for the far side. Embeddings are
the caller's (``SamViews`` keeps one per view).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np
from scipy.spatial import cKDTree

from qg_dist.config import SelectConfig
from qg_dist.query.cluster import ClusterParams
from qg_dist.query.views import RenderedView
from qg_dist.select.pixels import dilate, erode, spread_points
from qg_dist.select.seed import IdLabels, click_ids, lift_seed, ring_ids, seed_core, shown_pixels

MIN_ANGLE_DEG = 20.0  # views prompted first are at least this far apart, seen from the seed


@dataclass
class Click:
    """The user's prompt in one view: points [n, 2] (x, y) pixels, labels [n] (1 positive, 0 negative), an
    optional box (x0, y0, x1, y1). Checked by ``qg_dist.select.run.check_click``."""

    view: int  # camera index
    points: np.ndarray
    labels: np.ndarray
    box: tuple[float, float, float, float] | None = None


@dataclass
class ViewOutcome:
    """What propagation did in one view."""

    index: int
    status: str  # clicked, kept, rejected, not shown, not prompted (over the views budget)
    round: int = 0
    shown: int = 0  # pixels the seed shows on
    iou: float = math.nan  # SAM's predicted IoU
    recall: float = math.nan  # share of the shown pixels the mask covers
    negative: float = math.nan  # share of the mask on the negatives' pixels
    mask: np.ndarray | None = field(default=None, repr=False)
    prompt: dict | None = field(default=None, repr=False)  # points, labels sent to SAM

    def report(self) -> dict:
        out = {"view": self.index, "status": self.status, "round": self.round, "shown_pixels": self.shown}
        for k in ("iou", "recall", "negative"):
            v = getattr(self, k)
            out[k] = None if math.isnan(v) else round(float(v), 4)
        out["mask_pixels"] = None if self.mask is None else int(self.mask.sum())
        return out


@dataclass
class Propagation:
    masks: dict[int, np.ndarray]  # camera index -> kept mask (the clicked view's first)
    outcomes: dict[int, ViewOutcome]
    seed: np.ndarray  # the final seed's ids
    negative: np.ndarray  # the negatives' ids
    timings: dict[str, float]


# predict(view, points=, labels=) -> an object with .mask [H, W] bool and .iou float (a SamPrediction)
Predictor = Callable[..., object]


def judge(mask: np.ndarray, iou: float, shown: np.ndarray, negpix: np.ndarray, cfg: SelectConfig, *,
          away: np.ndarray | None = None) -> tuple[bool, float, float]:
    """(keep, recall of the shown pixels, share of the mask on the negatives' pixels) of one view's mask.
    Kept when: SAM's predicted IoU >= min_iou; it covers >= min_recall of the shown pixels; <= max_negative
    of it lies on the negatives' pixels ``negpix``; it covers <= max_swallow of ``away`` (the negatives'
    pixels away from the seed; default ``negpix``) when there are some; its area is <= max_growth times the
    box around the shown pixels (a mask of the whole frame fails the last two)."""
    n = int(mask.sum())
    ns = int(shown.sum())
    recall = float((mask & shown).sum() / max(ns, 1))
    neg = float((mask & negpix).sum() / n) if n else 1.0
    away = negpix if away is None else away
    na = int(away.sum())
    swallow = float((mask & away).sum() / na) if na >= 8 else 0.0
    box = 0
    if ns:
        rows, cols = np.flatnonzero(shown.any(axis=1)), np.flatnonzero(shown.any(axis=0))
        box = (rows[-1] - rows[0] + 1) * (cols[-1] - cols[0] + 1)
    keep = (n > 0 and iou >= cfg.min_iou and recall >= cfg.min_recall and neg <= cfg.max_negative
            and swallow <= cfg.max_swallow and n <= cfg.max_growth * max(box, 1))
    return keep, recall, neg


def choose_views(cands: list[tuple[int, int, np.ndarray]], budget: int) -> list[int]:
    """Up to ``budget`` view indices of ``cands`` [(shown pixels, index, direction [3] unit)], most shown
    first, each at least MIN_ANGLE_DEG from those picked while any such is left, then the rest by count."""
    order = sorted(cands, key=lambda c: (-c[0], c[1]))
    picked: list[tuple[int, int, np.ndarray]] = []
    cos_min = math.cos(math.radians(MIN_ANGLE_DEG))
    for c in order:
        if len(picked) >= budget:
            break
        if all(float(c[2] @ p[2]) < cos_min for p in picked):
            picked.append(c)
    for c in order:
        if len(picked) >= budget:
            break
        if all(c[1] != p[1] for p in picked):
            picked.append(c)
    return [c[1] for c in picked]


def _extent(pts: np.ndarray) -> float:
    if len(pts) < 2:
        return 0.0
    lo, hi = np.quantile(pts, [0.02, 0.98], axis=0)
    return float(np.linalg.norm(hi - lo))


def propagate(views: Mapping[int, RenderedView], query_views: list[int], click: Click, predict: Predictor,
              positions, n_gaussians: int, cfg: SelectConfig, *, band: Callable[[RenderedView], int],
              cluster: ClusterParams | None = None) -> Propagation:
    """The kept masks of a click (see the module docstring). ``views[i]``: the RenderedView of camera i;
    ``query_views``: the views to prompt; ``predict(view, points=, labels=, box=)``: SAM on a view;
    ``positions``: the scene's centres (``take``); ``band(view)``: its boundary band in pixels;
    ``cluster``: the k-NN eps of the seed's core, ``seed_core`` (default: the QueryConfig defaults')."""
    cluster = ClusterParams.of() if cluster is None else cluster
    t: dict[str, float] = {"sam": 0.0, "prompt": 0.0}
    v0 = views[click.view]
    t0 = time.perf_counter()
    pred0 = predict(v0, points=click.points, labels=click.labels, box=click.box)
    t["sam"] += time.perf_counter() - t0
    m0 = np.asarray(pred0.mask, bool)
    outcomes = {click.view: ViewOutcome(click.view, "clicked", 0, int(m0.sum()), float(pred0.iou), mask=m0)}
    if not m0.any():
        return Propagation({}, outcomes, np.zeros(0, np.int64), np.zeros(0, np.int64), t)
    t0 = time.perf_counter()
    b0 = band(v0)
    lifted0 = lift_seed(v0, m0, band=b0)
    seed0 = seed_core(lifted0, positions, cluster)
    neg = ring_ids(v0, m0, inner=b0, width=max(2 * b0, 4), exclude=lifted0)
    negs = click.points[np.asarray(click.labels) == 0]
    if len(negs):
        neg = np.union1d(neg, np.setdiff1d(click_ids(v0, negs), lifted0))
    masks = {click.view: m0}
    lifted = {click.view: seed0}
    seed = seed0
    budget = cfg.views if cfg.views > 0 else len(query_views)
    others = [i for i in query_views if i != click.view]
    t["prompt"] += time.perf_counter() - t0
    for rnd in range(1, cfg.rounds + 1):
        if rnd > 1:
            allv = np.concatenate([lifted[i] for i in masks])
            u, c = np.unique(allv, return_counts=True)
            grown = seed_core(np.union1d(seed0, u[c >= cfg.support]), positions, cluster)
            if len(grown) == len(seed) or budget <= 0:
                break
            seed = grown
        t0 = time.perf_counter()
        labels = IdLabels(n_gaussians, seed, np.setdiff1d(neg, seed))
        seed_pos = np.asarray(positions.take(seed), np.float64)
        tree = cKDTree(seed_pos)
        near = cfg.near * _extent(seed_pos)
        centre = np.median(seed_pos, axis=0)
        shown_of, cands = {}, []
        for i in others:
            if i in masks:
                continue
            v = views[i]
            lab = labels.of(v.max_id)
            shown = shown_pixels(v, lab, seed_pos, tree, positions, near=near, min_direct=cfg.min_pixels)
            n = int(shown.sum())
            if n < cfg.min_pixels:
                outcomes.setdefault(i, ViewOutcome(i, "not shown", rnd, n))
                continue
            d = v.camera.center - centre
            cands.append((n, i, d / max(float(np.linalg.norm(d)), 1e-12)))
            shown_of[i] = (shown, lab == 2)
        chosen = choose_views(cands, budget)
        for n, i, _ in cands:  # a view rejected in an earlier round and not prompted again stays rejected
            if i not in chosen and (i not in outcomes or outcomes[i].status != "rejected"):
                outcomes[i] = ViewOutcome(i, "not prompted", rnd, n)
        t["prompt"] += time.perf_counter() - t0
        for i in chosen:
            v = views[i]
            shown, negpix = shown_of[i]
            t0 = time.perf_counter()
            b = band(v)
            inner = erode(shown, 1)
            pos = spread_points(inner if inner.sum() >= cfg.points else shown, cfg.points)
            away = negpix & ~dilate(shown, 2 * b)
            negp = spread_points(away, cfg.negatives) if cfg.negatives else np.zeros((0, 2))
            pts = np.concatenate([pos, negp]) if len(negp) else pos
            labs = np.concatenate([np.ones(len(pos)), np.zeros(len(negp))])
            t["prompt"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            pred = predict(v, points=pts, labels=labs, box=None)
            t["sam"] += time.perf_counter() - t0
            m = np.asarray(pred.mask, bool)
            keep, recall, negshare = judge(m, float(pred.iou), shown, negpix, cfg, away=away)
            outcomes[i] = ViewOutcome(i, "kept" if keep else "rejected", rnd, int(shown.sum()), float(pred.iou),
                                      recall, negshare, m, {"points": pts.tolist(), "labels": labs.tolist()})
            if keep:
                masks[i] = m
                lifted[i] = lift_seed(v, m, band=b)
        budget -= len(chosen)
        if budget <= 0:
            break
    return Propagation(masks, outcomes, seed, neg, t)
