"""The state of ``qg serve``: one resident query session, SAM on its views, the answers given so far.

    svc = Service(session, sam, out_dir)      # session: QuerySession(..., resident=True)
    svc.start()                               # warm-up in a thread: views, label channels, embeddings
    svc.query("red car", multi=False)         # -> the answer dict of POST /api/query
    svc.select("orbit_0003", [[412, 230]], [1])
    svc.ply(slug, rank) / svc.parquet_row(slug, rank) / svc.overlay_png(slug, rank, view, width)

Threading. Every computation on the session (warm-up, a query, a selection, an instance's PLY) holds one
lock: the session's views, caches, segmenter and executor are not made for concurrent use, and requests
served one at a time give exactly the ids they would alone. What needs no session compute is served
without it, so it never waits behind a long request: the health check, the state and progress, the view
list and images (encoded once), overlays and Parquet rows of answers already given (read-only arrays).

Warm paths. ``start`` renders every query view (``QuerySession.warm``: with a ChannelSegmenter such as
annotations, the label channels of every text its vocabulary names ride along in the same render pass),
keeps them all in memory (a resident session), and encodes every view with SAM when one is given. A text
query then renders nothing: it segments from memory, lifts in O(mask) per view (qg_dist/run/resident.py)
and reduces; a selection runs only SAM's decoder (one run per prompted view) and the reducer.

Answers are kept by slug (the query's folder name; ``--all`` appended for a multi query), the latest
``keep`` of them; a PLY is written into ``OUT/<slug>/instance_<rank>.ply`` (atomically) when first asked for.
"""

from __future__ import annotations

import io
import re
import threading
import time
import traceback
from collections import OrderedDict
from pathlib import Path

import numpy as np
from PIL import Image

from qg_dist.errors import QGInputError
from qg_dist.run.outputs import HIGHLIGHT, result_rows, table_bytes, write_query_outputs
from qg_dist.scene.ply_write import write_ply
from qg_dist.util.images import to_uint8
from qg_dist.util.slug import slugify

SLUG = re.compile(r"^[a-z0-9]+(?:-{1,2}[a-z0-9]+)*$")
MAX_SLUG = 120
LUT_MAX = 50_000_000  # answers on scenes up to this many Gaussians keep a dense id table for overlays


class NotFound(LookupError):
    """An unknown view, answer or rank (404)."""


class NotReady(RuntimeError):
    """The service is still warming up, or failed to (503)."""


def check_slug(slug: str) -> str:
    """``slug`` when it is a slug as ``slugify`` makes them (NotFound otherwise): nothing else reaches a path."""
    if not isinstance(slug, str) or len(slug) > MAX_SLUG or not SLUG.match(slug):
        raise NotFound(f"no answer {str(slug)[:40]!r}")
    return slug


class Answer:
    """One query's or selection's result as the API gives it, and what its downloads need."""

    def __init__(self, kind: str, text: str, slug: str, res, rows: list[dict], seconds: float, n: int,
                 extra: dict | None = None):
        self.kind, self.text, self.slug, self.result, self.rows = kind, text, slug, res, rows
        self.seconds, self.extra = seconds, extra or {}
        self._cover: dict[int, np.ndarray] = {}
        self._n = n

    def json(self) -> dict:
        """The API's body (serve/encode.py writes it): each instance's ``gaussian_ids`` an int64 array."""
        out = {"kind": self.kind, "query": self.text, "slug": self.slug, "seconds": round(self.seconds, 4),
               "timings": {k: round(float(v), 4) for k, v in self.result.timings.items()},
               "views_used": int(self.result.views_used),
               "instances": [{"rank": int(r["rank"]), "n_gaussians": int(r["n_gaussians"]),
                              "gaussian_ids": np.ascontiguousarray(r["gaussian_ids"], np.int64),  # serve/encode.py
                              "centroid": list(r["centroid"]), "bbox_min": list(r["bbox_min"]),
                              "bbox_max": list(r["bbox_max"]), "score": float(r["score"])} for r in self.rows]}
        out.update(self.extra)
        return out

    def row(self, rank: int) -> dict:
        for r in self.rows:
            if int(r["rank"]) == rank:
                return r
        raise NotFound(f"{self.slug} has no instance {rank}")

    def covers(self, rank: int, max_id: np.ndarray) -> np.ndarray:
        """[H, W] bool: the pixels instance ``rank``'s Gaussians win in a max-weight map."""
        ids = np.asarray(self.row(rank)["gaussian_ids"], np.int64)
        if self._n > LUT_MAX:
            return np.isin(max_id, ids)
        lut = self._cover.get(rank)
        if lut is None:
            lut = np.zeros(self._n + 1, bool)
            lut[ids] = True
            self._cover[rank] = lut
        return lut[np.where(max_id >= 0, max_id, self._n)]


class Service:
    def __init__(self, session, sam=None, out_dir: str | Path = "out/serve", *, keep: int = 64,
                 write_previews: bool = False):
        self.session = session
        self.sam = sam  # qg_dist.select.run.SamViews, or None: no selection
        self.out = Path(out_dir)
        self.keep = keep
        self.write_previews = write_previews
        self.lock = threading.Lock()
        self.state = "starting"
        self.error: str | None = None
        self.progress = {"step": "starting", "done": 0, "total": 0}
        self.busy: str | None = None
        self.started = time.time()
        self.ready_seconds: float | None = None
        self.answers: OrderedDict[str, Answer] = OrderedDict()
        self.names = {c.name: i for i, c in enumerate(session.cams)}
        self.query_views = session.view_indices()
        self._png: dict[tuple[str, int], bytes] = {}
        self._png_lock = threading.Lock()
        self.counts = {"query": 0, "select": 0}

    # -- start-up ------------------------------------------------------------------------------------------

    def _step(self, step: str, done: int, total: int) -> None:
        self.progress = {"step": step, "done": int(done), "total": int(total)}

    def warm_up(self) -> None:
        """Render every query view (with the vocabulary's label channels), encode each with SAM."""
        t0 = time.perf_counter()
        try:
            with self.lock:
                n = len(self.query_views)
                self._step("rendering views", 0, n)
                self.session.warm(progress=False, on_view=lambda d, t: self._step("rendering views", d, t))
                for i in self.query_views:  # what every query's lifting reads: made now, not by the first query
                    self.session.view_totals(self.session.view(i))
                if self.sam is not None:
                    for k, i in enumerate(self.query_views):
                        self._step("encoding views for SAM", k, n)
                        self.sam.embedding(self.session.view(i))
                    self._step("encoding views for SAM", n, n)
            self.ready_seconds = time.perf_counter() - t0
            self.state = "ok"
            self._step("ready", 1, 1)
        except Exception as exc:  # the server stays up and says why on /api/health
            self.error = f"{type(exc).__name__}: {exc}"
            self.state = "failed"
            traceback.print_exc()

    def start(self) -> threading.Thread:
        t = threading.Thread(target=self.warm_up, name="qg-serve-warm-up", daemon=True)
        t.start()
        return t

    def health(self) -> tuple[int, dict]:
        if self.state == "ok":
            return 200, {"status": "ok"}
        body = {"status": self.state, "progress": self.progress}
        if self.error:
            body["error"] = self.error
        return 503, body

    def status(self) -> dict:
        return {"status": self.state, "progress": self.progress, "busy": self.busy, "error": self.error,
                "uptime_s": round(time.time() - self.started, 1), "ready_seconds": self.ready_seconds,
                "n_gaussians": len(self.session.source), "views": len(self.query_views),
                "text_queries": self.session.segmenter is not None, "select": self.sam is not None,
                "answered": dict(self.counts)}

    def _ready(self) -> None:
        if self.state != "ok":
            raise NotReady(self.error if self.state == "failed" else
                           f"{self.state}: {self.progress['step']} {self.progress['done']}/{self.progress['total']}")

    # -- answers -------------------------------------------------------------------------------------------

    def _keep(self, ans: Answer) -> Answer:
        self.answers[ans.slug] = ans
        self.answers.move_to_end(ans.slug)
        while len(self.answers) > self.keep:
            self.answers.popitem(last=False)
        return ans

    def _answer(self, kind: str, text: str, slug: str, res, t0: float, extra: dict | None = None) -> Answer:
        rows = result_rows(res, self.session.source.positions)
        if self.write_previews:
            write_query_outputs(self.out, self.session.source, self.session.view, res)
        res.masks = []  # the answer keeps ids, not every view's mask
        return self._keep(Answer(kind, text, slug, res, rows, time.perf_counter() - t0, len(self.session.source),
                                 extra))

    def query(self, text: str, multi: bool = False) -> dict:
        self._ready()
        if self.session.segmenter is None:
            raise QGInputError(None, "this server has no text segmenter (started with --segmenter none): "
                                     "use POST /api/select")
        if not text.strip():
            raise QGInputError(None, "the query text is empty")
        with self.lock:
            self.busy = f"query {text[:60]!r}"
            try:
                t0 = time.perf_counter()
                res = self.session.query(text, multi=multi)
                slug = slugify(text) + ("--all" if multi else "")
                ans = self._answer("query", text, slug, res, t0)
                self.counts["query"] += 1
            finally:
                self.busy = None
        return ans.json()

    def select(self, view: str, points, labels, box=None) -> dict:
        from qg_dist.select.run import check_click, select

        self._ready()
        if self.sam is None:
            raise QGInputError(None, "this server has no SAM (start it with --sam-model DIR): no selection")
        click = check_click(self.session.cams, view, points, labels, box)
        with self.lock:
            self.busy = f"select {view}"
            try:
                t0 = time.perf_counter()
                sel = select(self.session, self.sam, click)
                rep = sel.report()
                extra = {"view": view, "views_kept": rep["views_kept"], "seed_gaussians": rep["seed_gaussians"]}
                ans = self._answer("select", sel.label, slugify(sel.label), sel.result, t0, extra)
                self.counts["select"] += 1
            finally:
                self.busy = None
        return ans.json()

    def answer(self, slug: str) -> Answer:
        ans = self.answers.get(check_slug(slug))
        if ans is None:
            raise NotFound(f"no answer {slug!r} (ask POST /api/query or /api/select first)")
        return ans

    # -- downloads -----------------------------------------------------------------------------------------

    def ply(self, slug: str, rank: int) -> Path:
        """OUT/<slug>/instance_<rank>.ply, written on first request."""
        ans = self.answer(slug)
        ids = np.asarray(ans.row(rank)["gaussian_ids"], np.int64)
        path = self.out / ans.slug / f"instance_{int(rank)}.ply"
        if not path.is_file():
            with self.lock:  # reads the scene's rows (a store: through its tile cache)
                if not path.is_file():
                    write_ply(path, self.session.source.subset(ids))
        return path

    def parquet_row(self, slug: str, rank: int) -> bytes:
        return table_bytes([self.answer(slug).row(rank)])

    def view_index(self, name: str) -> int:
        i = self.names.get(name) if isinstance(name, str) else None
        if i is None or i not in self.query_views:
            raise NotFound(f"no query view {str(name)[:80]!r} (GET /api/views lists them)")
        return i

    def views(self) -> list[dict]:
        self._ready()
        out = []
        for i in self.query_views:
            c = self.session.cams[i]
            out.append({"name": c.name, "index": i, "width": c.width, "height": c.height,
                        "url": f"/api/views/{c.name}.png"})
        return out

    def _resident(self, i: int):
        v = self.session.views.cached(i)  # resident: always there once warm; never renders outside the lock
        if v is None:
            raise NotReady("view not rendered yet")
        return v

    def view_png(self, name: str, width: int = 0) -> bytes:
        self._ready()
        i = self.view_index(name)
        key = (name, int(width))
        png = self._png.get(key)
        if png is None:
            img = Image.fromarray(to_uint8(self._resident(i).rgb))
            if 0 < width < img.width:
                img = img.resize((width, max(1, round(img.height * width / img.width))), Image.BILINEAR)
            buf = io.BytesIO()
            img.save(buf, format="PNG", compress_level=1)
            png = buf.getvalue()
            with self._png_lock:
                self._png[key] = png
        return png

    def overlay_png(self, slug: str, rank: int, name: str, width: int = 0) -> bytes:
        """An RGBA PNG, transparent but where instance ``rank`` of answer ``slug`` wins pixels of view
        ``name`` (tinted): laid over the view's image by the page."""
        self._ready()
        ans = self.answer(slug)
        i = self.view_index(name)
        cover = ans.covers(rank, self._resident(i).max_id)
        h, w = cover.shape
        if 0 < width < w:  # max-pool to the thumbnail: a thin instance stays visible
            f = int(np.ceil(w / width))
            hh, ww = -(-h // f), -(-w // f)
            pad = np.zeros((hh * f, ww * f), bool)
            pad[:h, :w] = cover
            cover = pad.reshape(hh, f, ww, f).any(axis=(1, 3))
        rgba = np.zeros(cover.shape + (4,), np.uint8)
        rgba[cover, :3] = (HIGHLIGHT * 255).astype(np.uint8)
        rgba[cover, 3] = 170
        buf = io.BytesIO()
        Image.fromarray(rgba, "RGBA").save(buf, format="PNG", compress_level=1)
        return buf.getvalue()
