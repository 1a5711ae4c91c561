"""Query outputs: ``instances.parquet`` (one row per instance), ``<slug>/instance_<rank>.ply``,
``<slug>/preview.png``, and ``run.json`` (what the run did). Every file is written to a temporary name and
renamed.

instances.parquet columns: query (str), rank (int64), gaussian_ids (list<int64>, input vertex order),
n_gaussians (int64), centroid / bbox_min / bbox_max (list<float64>, 3 values), score (float64),
views_used (int64), and time_<stage>_s (float64) for render, segment, lift, fusion, cluster, consistency,
completion.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from qg_dist.query.pipeline import QueryResult
from qg_dist.query.positions import as_positions
from qg_dist.query.views import RenderedView
from qg_dist.scene.ply_write import write_ply
from qg_dist.util.atomic import atomic_path, atomic_write_text
from qg_dist.util.narrow import col_max, col_min
from qg_dist.util.images import save_png, to_uint8
from qg_dist.util.slug import slugify

STAGES = ("render", "segment", "lift", "fusion", "cluster", "consistency", "completion")

SCHEMA = pa.schema(
    [("query", pa.string()), ("rank", pa.int64()), ("gaussian_ids", pa.list_(pa.int64())),
     ("n_gaussians", pa.int64()), ("centroid", pa.list_(pa.float64(), 3)), ("bbox_min", pa.list_(pa.float64(), 3)),
     ("bbox_max", pa.list_(pa.float64(), 3)), ("score", pa.float64()), ("views_used", pa.int64())]
    + [(f"time_{s}_s", pa.float64()) for s in STAGES]
)


def result_rows(res: QueryResult, positions, render_seconds: float = 0.0) -> list[dict]:
    """positions: the scene's [N, 3] array or a positions source (qg_dist/query/positions.py)."""
    positions = as_positions(positions)
    rows = []
    for inst in res.instances:
        p = positions.take(inst.ids).astype(np.float64)
        row = {"query": res.query, "rank": inst.rank, "gaussian_ids": inst.ids.astype(np.int64),
               "n_gaussians": len(inst.ids), "centroid": p.mean(axis=0).tolist(),
               "bbox_min": col_min(p).tolist(), "bbox_max": col_max(p).tolist(),
               "score": inst.score, "views_used": res.views_used}
        for s in STAGES:
            row[f"time_{s}_s"] = render_seconds if s == "render" else float(res.timings.get(s, 0.0))
        rows.append(row)
    return rows


def table_of(rows: list[dict]) -> pa.Table:
    """The instances table (``SCHEMA``) of result rows."""
    cols = {f.name: [r[f.name] for r in rows] for f in SCHEMA}
    cols["gaussian_ids"] = [np.asarray(v, np.int64) for v in cols["gaussian_ids"]]
    return pa.Table.from_pydict(cols, schema=SCHEMA)


def table_bytes(rows: list[dict]) -> bytes:
    """The Parquet file of ``rows`` (a download of one instance's row) as bytes."""
    sink = pa.BufferOutputStream()
    pq.write_table(table_of(rows), sink)
    return sink.getvalue().to_pybytes()


def write_table(path: str | os.PathLike, rows: list[dict]) -> None:
    table = table_of(rows)
    with atomic_path(path, suffix=".parquet") as tmp:
        pq.write_table(table, tmp)


def read_table(path: str | os.PathLike) -> pa.Table:
    return pq.read_table(path)


HIGHLIGHT = np.array([1.0, 0.25, 0.1], np.float32)  # the tint of an instance's pixels in every picture


def _highlight(view: RenderedView, ids: np.ndarray) -> np.ndarray:
    """The view with the pixels the instance's Gaussians win (its max-weight map) tinted: no re-render, so
    a batch of many queries on a city pays O(pixels) per preview."""
    cover = np.isin(view.max_id, np.asarray(ids, np.int64)).astype(np.float32)
    base = view.rgb * (0.45 + 0.55 * cover[..., None])
    return base * (1 - 0.5 * cover[..., None]) + HIGHLIGHT * 0.5 * cover[..., None]


def _mask_panel(view: RenderedView, mask: np.ndarray) -> np.ndarray:
    img = view.rgb * 0.4
    img[mask] = 0.35 * view.rgb[mask] + 0.65 * np.array([0.1, 0.9, 0.3], np.float32)
    return img


def write_query_outputs(out_dir: str | os.PathLike, source, view_of, res: QueryResult) -> Path:
    """PLY subset per instance (rows gathered from ``source``, a scene source) and a preview: highlighted
    instance (left) beside the view's mask (right), for the view whose mask is largest. ``view_of(index)``:
    the RenderedView of a camera index (from memory or the run cache: a resumed job loads only that one)."""
    d = Path(out_dir) / slugify(res.query)
    d.mkdir(parents=True, exist_ok=True)
    for inst in res.instances:
        write_ply(d / f"instance_{inst.rank}.ply", source.subset(inst.ids))
    if res.masks:
        areas = [m.sum() for m in res.masks]
        k = int(np.argmax(areas)) if any(areas) else 0
        view = view_of(res.view_indices[k])
        left = _highlight(view, res.instances[0].ids) if res.instances else view.rgb * 0.45
        gap = np.full((left.shape[0], 6, 3), 0.1, np.float32)
        save_png(d / "preview.png", to_uint8(np.concatenate([left, gap, _mask_panel(view, res.masks[k])], 1)))
    return d


def write_views_sheet(path: str | os.PathLike, view_of, indices: list[int], ids: np.ndarray, labels: list[str], *,
                      thumb: int = 320, cols: int = 4) -> None:
    """A contact sheet of the instance ``ids`` highlighted (``_highlight``) in the views ``indices``."""
    from qg_dist.util.images import contact_sheet

    if not indices:
        return
    imgs = [to_uint8(_highlight(view_of(i), ids)) for i in indices]
    save_png(path, contact_sheet(imgs, labels, thumb=thumb, cols=min(cols, len(imgs))))


def write_masks_sheet(path: str | os.PathLike, panels: list[tuple[RenderedView, np.ndarray, np.ndarray, np.ndarray, str]],
                      *, thumb: int = 320, cols: int = 4) -> None:
    """A contact sheet of masks made in views: per panel (view, mask [H, W] bool, points [n, 2] (x, y),
    labels [n] (1 positive, drawn green; 0 negative, red), caption), the mask tinted on the view."""
    from PIL import Image, ImageDraw

    from qg_dist.util.images import contact_sheet

    imgs = []
    for view, mask, pts, labs, _ in panels:
        im = Image.fromarray(to_uint8(_mask_panel(view, np.asarray(mask, bool))))
        d = ImageDraw.Draw(im)
        r = max(2, round(max(im.size) / 120))
        for (x, y), lab in zip(np.asarray(pts).reshape(-1, 2), np.asarray(labs).reshape(-1)):
            d.ellipse([x - r, y - r, x + r, y + r], fill=(40, 255, 60) if lab else (255, 40, 40), outline=(0, 0, 0))
        imgs.append(np.asarray(im))
    if imgs:
        save_png(path, contact_sheet(imgs, [p[4] for p in panels], thumb=thumb, cols=min(cols, len(imgs))))


def write_run_json(path: str | os.PathLike, info: dict) -> None:
    atomic_write_text(path, json.dumps(info, indent=1))
