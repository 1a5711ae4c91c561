"""Evaluate a results folder against ground truth: per-query and mean metrics, printed and in eval.parquet."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from qg_dist.errors import QGInputError
from qg_dist.evaluate.metrics import iou_2d, iou_3d
from qg_dist.query.views import is_held_out
from qg_dist.segment.annotations import match_instances
from qg_dist.util.atomic import atomic_path


def predictions_by_query(results_path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Union of the returned instances' ids per query. The query list comes from run.json beside the table
    (so queries that found nothing count, with no ids), else from the table."""
    try:
        t = pq.read_table(results_path, columns=["query", "gaussian_ids"])
    except FileNotFoundError:
        raise QGInputError(results_path, "no such file (run qg query/batch with --out first)") from None
    except (pa.ArrowInvalid, OSError) as exc:
        raise QGInputError(results_path, f"not a readable Parquet table: {exc}") from None
    out: dict[str, list] = {}
    for q, ids in zip(t.column("query").to_pylist(), t.column("gaussian_ids").to_pylist()):
        out.setdefault(q, []).append(np.asarray(ids, np.int64))
    run = Path(results_path).parent / "run.json"
    queries = json.loads(run.read_text())["queries"] if run.is_file() else list(out)
    return {q: np.unique(np.concatenate(out[q])) if out.get(q) else np.empty(0, np.int64) for q in queries}


def evaluate(source, instances, cams, preds: dict[str, np.ndarray], *, queries: list[str] | None = None,
             holdout_every: int = 8, backend: str = "cpu", weighted: bool = True,
             progress: bool = True) -> list[dict]:
    """Metric rows per query on a labelled scene source (``source.labelled``); the visibility-weighted 3D
    IoU is NaN where the source gives no per-Gaussian blend weights (a store)."""
    queries = list(preds) if queries is None else queries
    held = [c for i, c in enumerate(cams) if is_held_out(i, holdout_every)] or list(cams)
    gts = source.ground_truth([match_instances(instances, q) for q in queries])
    pairs = [(g, preds.get(q, np.empty(0, np.int64))) for q, g in zip(queries, gts)]
    px = iou_2d(source, held, pairs, backend=backend, progress=progress)
    vis = source.visibility(cams, backend=backend, progress=progress) if weighted else None
    rows = []
    for q, (g, p), c in zip(queries, pairs, px):
        rows.append({"query": q, "gt_gaussians": len(g), "pred_gaussians": len(p), "iou_2d": c.iou,
                     "iou_3d": iou_3d(g, p), "iou_3d_weighted": iou_3d(g, p, vis) if vis is not None else math.nan,
                     "heldout_views": len(held)})
    return rows


def mean_row(rows: list[dict]) -> dict:
    def m(k):
        v = [r[k] for r in rows if not math.isnan(r[k])]
        return float(np.mean(v)) if v else math.nan

    return {"query": "MEAN", "gt_gaussians": int(sum(r["gt_gaussians"] for r in rows)),
            "pred_gaussians": int(sum(r["pred_gaussians"] for r in rows)), "iou_2d": m("iou_2d"),
            "iou_3d": m("iou_3d"), "iou_3d_weighted": m("iou_3d_weighted"),
            "heldout_views": rows[0]["heldout_views"] if rows else 0}


def format_table(rows: list[dict]) -> str:
    w = max([len("query")] + [len(r["query"]) for r in rows])
    head = f"{'query':<{w}}  {'2D IoU':>7}  {'3D IoU':>7}  {'3D IoU(w)':>9}  {'GT':>9}  {'pred':>9}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['query']:<{w}}  {r['iou_2d']:7.3f}  {r['iou_3d']:7.3f}  {r['iou_3d_weighted']:9.3f}  "
                     f"{r['gt_gaussians']:9,d}  {r['pred_gaussians']:9,d}")
    return "\n".join(lines)


def write_eval(path: str | os.PathLike, rows: list[dict]) -> None:
    table = pa.Table.from_pylist(rows)
    with atomic_path(Path(path), suffix=".parquet") as tmp:
        pq.write_table(table, tmp)
