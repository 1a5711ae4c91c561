"""Query outputs: ``instances.parquet`` (one row per instance), ``<slug>/instance_<rank>.ply``, ``<slug>/preview.png``.

instances.parquet columns: query (str), rank (int64), gaussian_ids (list<int64>, input vertex order),
n_gaussians (int64), centroid / bbox_min / bbox_max (list<float64>, 3 values), score (float64),
views_used (int64), and time_<stage>_s (float64) for render, segment, lift, fusion, cluster, completion.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from qg_dist.query.pipeline import QueryResult
from qg_dist.query.views import RenderedView
from qg_dist.scene.model import GaussianScene
from qg_dist.scene.ply_write import write_ply
from qg_dist.util.atomic import atomic_path
from qg_dist.util.images import save_png, to_uint8
from qg_dist.util.slug import slugify

STAGES = ("render", "segment", "lift", "fusion", "cluster", "completion")

SCHEMA = pa.schema(
    [("query", pa.string()), ("rank", pa.int64()), ("gaussian_ids", pa.list_(pa.int64())),
     ("n_gaussians", pa.int64()), ("centroid", pa.list_(pa.float64(), 3)), ("bbox_min", pa.list_(pa.float64(), 3)),
     ("bbox_max", pa.list_(pa.float64(), 3)), ("score", pa.float64()), ("views_used", pa.int64())]
    + [(f"time_{s}_s", pa.float64()) for s in STAGES]
)


def result_rows(res: QueryResult, positions: np.ndarray, render_seconds: float = 0.0) -> list[dict]:
    rows = []
    for inst in res.instances:
        p = positions[inst.ids].astype(np.float64)
        row = {"query": res.query, "rank": inst.rank, "gaussian_ids": inst.ids.astype(np.int64),
               "n_gaussians": len(inst.ids), "centroid": p.mean(axis=0).tolist(),
               "bbox_min": p.min(axis=0).tolist(), "bbox_max": p.max(axis=0).tolist(),
               "score": inst.score, "views_used": res.views_used}
        for s in STAGES:
            row[f"time_{s}_s"] = render_seconds if s == "render" else float(res.timings.get(s, 0.0))
        rows.append(row)
    return rows


def write_table(path: str | os.PathLike, rows: list[dict]) -> None:
    cols = {f.name: [r[f.name] for r in rows] for f in SCHEMA}
    cols["gaussian_ids"] = [np.asarray(v, np.int64) for v in cols["gaussian_ids"]]
    table = pa.Table.from_pydict(cols, schema=SCHEMA)
    with atomic_path(path, suffix=".parquet") as tmp:
        pq.write_table(table, tmp)


def read_table(path: str | os.PathLike) -> pa.Table:
    return pq.read_table(path)


def _highlight(scene: GaussianScene, view: RenderedView, ids: np.ndarray) -> np.ndarray:
    from qg_dist.render.api import render_partial

    member = np.zeros(len(scene), np.float32)
    member[ids] = 1.0
    part = render_partial(scene, view.camera, features=member[:, None])
    alpha = 1.0 - part.transmittance
    cover = np.clip(part.feature[..., 0] / np.maximum(alpha, 1e-6), 0, 1) * (alpha > 0.05)
    base = view.rgb * (0.45 + 0.55 * cover[..., None])
    tint = np.array([1.0, 0.25, 0.1], np.float32)
    return base * (1 - 0.5 * cover[..., None]) + tint * 0.5 * cover[..., None]


def _mask_panel(view: RenderedView, mask: np.ndarray) -> np.ndarray:
    img = view.rgb * 0.4
    img[mask] = 0.35 * view.rgb[mask] + 0.65 * np.array([0.1, 0.9, 0.3], np.float32)
    return img


def write_query_outputs(out_dir: str | os.PathLike, scene: GaussianScene, views: list[RenderedView],
                        res: QueryResult) -> Path:
    """PLY subset per instance and a preview: highlighted instance (left) beside the view's mask (right)."""
    d = Path(out_dir) / slugify(res.query)
    d.mkdir(parents=True, exist_ok=True)
    for inst in res.instances:
        write_ply(d / f"instance_{inst.rank}.ply", scene.subset(inst.ids))
    if views:
        areas = [m.sum() for m in res.masks]
        k = int(np.argmax(areas)) if any(areas) else 0
        left = _highlight(scene, views[k], res.instances[0].ids) if res.instances else views[k].rgb * 0.45
        gap = np.full((left.shape[0], 6, 3), 0.1, np.float32)
        save_png(d / "preview.png", to_uint8(np.concatenate([left, gap, _mask_panel(views[k], res.masks[k])], 1)))
    return d
