"""The HTTP face of ``qg serve``: a Starlette app over a ``Service`` (qg_dist/serve/service.py).

| request | answer |
|---|---|
| GET /api/health (no token) | 200 {"status": "ok"} once ready; 503 {"status": "starting", "progress": ...} before |
| GET /api/status | state, progress, what is running, what the server can do |
| POST /api/query {"text": str, "multi": bool} | {"query", "slug", "seconds", "timings", "views_used", "instances": [{"rank", "n_gaussians", "gaussian_ids", "centroid", "bbox_min", "bbox_max", "score"}]} |
| POST /api/select {"view", "points": [[x, y]], "labels": [1 or 0], "box": [x0, y0, x1, y1]?} | the same shape |
| GET /api/answers/<slug> | an answer given before |
| GET /api/views, /api/views/<name>.png[?w=W] | the query views, their images |
| GET /api/instances/<slug>/<rank>.ply / .parquet | the instance's PLY, its Parquet row |
| GET /api/instances/<slug>/<rank>/overlay/<name>.png[?w=W] | the instance's pixels in a view, for the page |
| GET / | the page (qg_dist/serve/page.html) |

Every /api/ request but health needs ``Authorization: Bearer <token>`` (401 otherwise, compared in constant
time). A bad request is a 4xx with {"error": "..."}: a body that is not a JSON object, too large (> 64 KiB),
a missing or wrongly typed field (400), an unknown view, answer or rank (404), an out-of-frame point (400),
the service still warming up (503). Path parameters are looked up (view names among the cameras, slugs
checked against the slug pattern and looked up among the answers): no request text reaches a file path.

Compute runs in Starlette's thread pool (``run_in_threadpool``), one request at a time behind the service's
lock; the event loop keeps answering health checks, the page and image requests meanwhile.
"""

from __future__ import annotations

import hmac
import json
import math
from importlib import resources

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, JSONResponse, Response
from starlette.routing import Route

from qg_dist.errors import QGInputError
from qg_dist.serve.encode import FastJSONResponse
from qg_dist.serve.service import NotFound, NotReady, Service

MAX_BODY = 64 << 10
MAX_TEXT = 1000
MAX_POINTS = 64


class BadRequest(ValueError):
    pass


def _error(status: int, msg: str) -> JSONResponse:
    return JSONResponse({"error": msg}, status_code=status)


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


async def _json_body(request: Request) -> dict:
    size = request.headers.get("content-length")
    if size is not None and (not size.isdigit() or int(size) > MAX_BODY):
        raise BadRequest(f"body larger than {MAX_BODY} bytes" if size.isdigit() else "bad Content-Length")
    body = b""
    async for chunk in request.stream():
        body += chunk
        if len(body) > MAX_BODY:
            raise BadRequest(f"body larger than {MAX_BODY} bytes")
    if not body:
        raise BadRequest("missing JSON body")
    try:
        data = json.loads(body)
    except (ValueError, UnicodeDecodeError) as exc:
        raise BadRequest(f"body is not JSON: {str(exc)[:120]}") from None
    if not isinstance(data, dict):
        raise BadRequest("body must be a JSON object")
    return data


def parse_query(data: dict) -> tuple[str, bool]:
    text, multi = data.get("text"), data.get("multi", False)
    if not isinstance(text, str):
        raise BadRequest('"text" must be a string')
    if len(text) > MAX_TEXT:
        raise BadRequest(f'"text" is longer than {MAX_TEXT} characters')
    if not isinstance(multi, bool):
        raise BadRequest('"multi" must be true or false')
    unknown = set(data) - {"text", "multi"}
    if unknown:
        raise BadRequest(f"unknown field(s) {sorted(unknown)}")
    return text, multi


def parse_select(data: dict) -> tuple[str, list, list, list | None]:
    view, points, labels, box = data.get("view"), data.get("points", []), data.get("labels"), data.get("box")
    if not isinstance(view, str):
        raise BadRequest('"view" must be a string (a view name)')
    if not isinstance(points, list) or len(points) > MAX_POINTS or not all(
            isinstance(p, list) and len(p) == 2 and all(_number(c) for c in p) for p in points):
        raise BadRequest(f'"points" must be a list of at most {MAX_POINTS} [x, y] number pairs')
    if labels is None:
        labels = [1] * len(points)
    if not isinstance(labels, list) or len(labels) != len(points) or not all(
            isinstance(v, int) and not isinstance(v, bool) and v in (0, 1) for v in labels):
        raise BadRequest('"labels" must be a list of 1 (positive) or 0 (negative), one per point')
    if box is not None and (not isinstance(box, list) or len(box) != 4 or not all(_number(c) for c in box)):
        raise BadRequest('"box" must be [x0, y0, x1, y1] numbers')
    unknown = set(data) - {"view", "points", "labels", "box"}
    if unknown:
        raise BadRequest(f"unknown field(s) {sorted(unknown)}")
    return view, points, labels, box


def _width(request: Request) -> int:
    w = request.query_params.get("w", "0")
    if not w.isdigit() or len(w) > 5:
        raise BadRequest('"w" must be a whole number of pixels')
    return int(w)


def _rank(text: str) -> int:
    if not text.isdigit() or len(text) > 6:
        raise NotFound(f"no instance {text[:20]!r}")
    return int(text)


def make_app(service: Service, token: str) -> Starlette:
    """The app; ``token``: what ``Authorization: Bearer`` must carry."""
    if not token:
        raise ValueError("an empty token would let anyone in")
    want = token.encode()
    page = resources.files("qg_dist.serve").joinpath("page.html").read_text(encoding="utf-8")

    def guarded(handler):
        async def endpoint(request: Request):
            auth = request.headers.get("authorization", "")
            scheme, _, got = auth.partition(" ")
            if scheme.lower() != "bearer" or not hmac.compare_digest(got.strip().encode(), want):
                return _error(401, "missing or wrong token (Authorization: Bearer <token>)")
            try:
                return await handler(request)
            except BadRequest as exc:
                return _error(413 if "larger than" in str(exc) else 400, str(exc))
            except QGInputError as exc:
                return _error(400, str(exc))
            except NotFound as exc:
                return _error(404, str(exc.args[0]) if exc.args else "not found")
            except NotReady as exc:
                return _error(503, str(exc))
        return endpoint

    async def health(request: Request):
        code, body = service.health()
        return JSONResponse(body, status_code=code)

    async def status(request: Request):
        return JSONResponse(service.status())

    async def query(request: Request):
        text, multi = parse_query(await _json_body(request))
        return FastJSONResponse(await run_in_threadpool(service.query, text, multi))

    async def select(request: Request):
        view, points, labels, box = parse_select(await _json_body(request))
        return FastJSONResponse(await run_in_threadpool(service.select, view, points, labels, box))

    async def answer(request: Request):
        return FastJSONResponse(service.answer(request.path_params["slug"]).json())

    async def views(request: Request):
        return JSONResponse({"views": service.views()})

    async def view_png(request: Request):
        png = await run_in_threadpool(service.view_png, request.path_params["name"], _width(request))
        return Response(png, media_type="image/png", headers={"Cache-Control": "private, max-age=3600"})

    async def instance_file(request: Request):
        slug, rank, ext = request.path_params["slug"], _rank(request.path_params["rank"]), request.path_params["ext"]
        if ext == "ply":
            path = await run_in_threadpool(service.ply, slug, rank)
            return FileResponse(path, media_type="application/octet-stream",
                                filename=f"{service.answer(slug).slug}_{rank}.ply")
        if ext == "parquet":
            data = await run_in_threadpool(service.parquet_row, slug, rank)
            return Response(data, media_type="application/vnd.apache.parquet", headers={
                "Content-Disposition": f'attachment; filename="{service.answer(slug).slug}_{rank}.parquet"'})
        raise NotFound(f"no .{ext[:10]} download (.ply or .parquet)")

    async def overlay(request: Request):
        png = await run_in_threadpool(service.overlay_png, request.path_params["slug"],
                                      _rank(request.path_params["rank"]), request.path_params["name"],
                                      _width(request))
        return Response(png, media_type="image/png")

    async def index(request: Request):
        return HTMLResponse(page)

    routes = [
        Route("/", index),
        Route("/api/health", health),
        Route("/api/status", guarded(status)),
        Route("/api/query", guarded(query), methods=["POST"]),
        Route("/api/select", guarded(select), methods=["POST"]),
        Route("/api/answers/{slug}", guarded(answer)),
        Route("/api/views", guarded(views)),
        Route("/api/views/{name}.png", guarded(view_png)),
        Route("/api/instances/{slug}/{rank}.{ext}", guarded(instance_file)),
        Route("/api/instances/{slug}/{rank}/overlay/{name}.png", guarded(overlay)),
    ]

    async def not_allowed(request: Request, exc):
        return _error(405, f"{request.method} not allowed on {request.url.path[:80]}")

    async def not_found(request: Request, exc):
        return _error(404, f"no such page {request.url.path[:80]}")

    return Starlette(routes=routes, exception_handlers={405: not_allowed, 404: not_found})
