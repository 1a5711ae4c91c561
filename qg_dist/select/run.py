"""One click-to-select on a query session: the click checked, SAM on the session's views, propagation
(qg_dist/select/propagate.py), then the same reducer as a text query (``QuerySession.masks_query``).

    sam = SamViews(SamOnnx(model_dir, store=run_cache.embeddings))
    click = check_click(session.cams, "orbit_0003", points=[[412, 230]], labels=[1])
    sel = select(session, sam, click)        # sel.result: a QueryResult; sel.report(): what run.json keeps
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from qg_dist.errors import QGInputError
from qg_dist.query.cluster import ClusterParams
from qg_dist.query.lift import auto_band
from qg_dist.query.pipeline import QueryResult
from qg_dist.query.views import RenderedView
from qg_dist.segment.sam_onnx import SamEmbedding, SamOnnx, SamPrediction, check_prompts
from qg_dist.select.propagate import Click, Propagation, propagate
from qg_dist.util.images import to_uint8


def check_click(cams, view: str, points=None, labels=None, box=None) -> Click:
    """The click on camera ``view`` (its img_name), checked: QGInputError with one line for an unknown view,
    points that are not [n, 2] numbers, labels that are not one 0/1 per point, anything outside the frame,
    an inverted box, or no positive point and no box."""
    names = {c.name: i for i, c in enumerate(cams)}
    if not isinstance(view, str) or view not in names:
        some = ", ".join(list(names)[:4])
        raise QGInputError(None, f"unknown view {str(view)[:80]!r} (the views are {some}, ...: "
                                 "GET /api/views or the cameras' img_name)")
    i = names[view]
    cam = cams[i]
    try:
        pts = np.zeros((0, 2)) if points is None or len(points) == 0 else np.asarray(points, np.float64)
        lab = None if labels is None else np.asarray(labels)
        if lab is not None and lab.dtype.kind not in "biuf":
            raise ValueError("labels must be numbers (1 positive, 0 negative)")
        if lab is not None and lab.size == 0 and len(pts) == 0:
            lab = None
        pts, lab, b = check_prompts((cam.height, cam.width), pts if len(pts) else None, lab, box)
    except (ValueError, TypeError) as exc:
        raise QGInputError(None, f"view {view}: {exc}") from None
    if not (lab == 1).any() and b is None:
        raise QGInputError(None, f"view {view}: give at least one positive point (label 1) or a box")
    return Click(i, pts, lab.astype(np.int64), None if b is None else tuple(float(x) for x in b))


def select_label(view: str, click: Click) -> str:
    """The 'query' text of a selection in the outputs: the view and its prompts, e.g.
    ``select orbit_0003 +412,230 -100,80`` (its folder: the slug of that)."""
    parts = [f"{'+' if l else '-'}{x:g},{y:g}" for (x, y), l in zip(click.points, click.labels)]
    if click.box is not None:
        parts.append("box " + ",".join(f"{v:g}" for v in click.box))
    return " ".join(["select", view, *parts])


class SamViews:
    """SAM on a session's views: each view's image (8-bit, as the run cache keeps it and text segmenters
    see it) encoded once and the embedding kept by camera index (4 MiB each; the SamOnnx ``store`` keeps
    them on disk across runs)."""

    def __init__(self, sam: SamOnnx):
        self.sam = sam
        self._emb: dict[int, SamEmbedding] = {}

    def embedding(self, v: RenderedView) -> SamEmbedding:
        e = self._emb.get(v.index)
        if e is None:
            e = self._emb[v.index] = self.sam.embed(to_uint8(v.rgb).astype(np.float32) / np.float32(255.0))
        return e

    def has(self, index: int) -> bool:
        return index in self._emb

    def predict(self, v: RenderedView, *, points=None, labels=None, box=None) -> SamPrediction:
        pts = None if points is None or len(points) == 0 else points
        return self.sam.predict(self.embedding(v), points=pts, labels=None if pts is None else labels, box=box)


class _Views:
    """The session's views by camera index (from memory, the run cache, or rendered now)."""

    def __init__(self, session):
        self.session = session

    def __getitem__(self, i: int) -> RenderedView:
        return self.session.view(i)


@dataclass
class Selection:
    label: str
    view: str
    result: QueryResult
    propagation: Propagation
    seconds: float

    def report(self) -> dict:
        """What run.json records of a selection: the click, each view's outcome, the seed's size, timings."""
        p = self.propagation
        kept = [o for o in p.outcomes.values() if o.status in ("clicked", "kept")]
        return {"label": self.label, "view": self.view, "seconds": round(self.seconds, 3),
                "seed_gaussians": int(len(p.seed)), "negative_gaussians": int(len(p.negative)),
                "views_kept": len(kept), "timings": {k: round(v, 4) for k, v in p.timings.items()},
                "views": [o.report() for o in sorted(p.outcomes.values(), key=lambda o: o.index)]}


def band_of(cfg_band: int):
    """The boundary band of a view (query.boundary_band; -1: auto from its size)."""
    return lambda v: auto_band(v.camera.width, v.camera.height) if cfg_band < 0 else int(cfg_band)


def select(session, sam: SamViews, click: Click, *, multi: bool = False) -> Selection:
    """Select the object under ``click`` in ``session``'s views and reduce it like a text query."""
    t0 = time.perf_counter()
    view = session.cams[click.view].name
    label = select_label(view, click)
    prop = propagate(_Views(session), session.view_indices(), click, sam.predict, session.source.positions,
                     len(session.source), session.cfg.select, band=band_of(session.cfg.query.boundary_band),
                     cluster=ClusterParams.of(session.cfg.query))
    timings = {"segment": prop.timings.get("sam", 0.0) + prop.timings.get("prompt", 0.0)}
    if prop.masks:
        res = session.masks_query(label, prop.masks, multi=multi, timings=timings)
    else:  # SAM found nothing at the click
        res = QueryResult(label, [], 0, [], timings, {}, [])
    return Selection(label, view, res, prop, time.perf_counter() - t0)
