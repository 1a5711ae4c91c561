"""``qg eval SCENE --labels L.npy --instances I.json --cameras CAMS.json --results DIR``: IoU table."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from qg_dist.cli.common import add_config_arg, beside, resolve_config
from qg_dist.errors import QGInputError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="2D occlusion-aware IoU (held-out views) and 3D IoU of query results",
                       description=__doc__)
    p.add_argument("scene")
    p.add_argument("--labels", help="labels.npy (default: beside the scene)")
    p.add_argument("--instances", help="instances.json (default: beside the scene)")
    p.add_argument("--cameras", help="cameras.json (default: beside the scene)")
    p.add_argument("--results", required=True, help="folder holding instances.parquet; eval.parquet is written there")
    p.add_argument("--no-weighted", action="store_true", help="skip the visibility-weighted 3D IoU")
    add_config_arg(p)
    p.set_defaults(run=run)


def run(args) -> int:
    from qg_dist.cameras.inria_json import read_cameras_json
    from qg_dist.evaluate.report import evaluate, format_table, mean_row, predictions_by_query, write_eval
    from qg_dist.scene.labels import read_instances
    from qg_dist.sources import open_source

    cfg = resolve_config(args)
    inst_p = args.instances or beside(args.scene, "instances.json")
    cams_p = args.cameras or beside(args.scene, "cameras.json")
    for flag, val in (("--instances", inst_p), ("--cameras", cams_p)):
        if not val:
            raise QGInputError(args.scene, f"{flag} not given and none beside the scene")
    source = open_source(args.scene).labelled(args.labels)
    preds = predictions_by_query(Path(args.results) / "instances.parquet")
    _, instances = read_instances(inst_p)
    rows = evaluate(source, instances, read_cameras_json(cams_p), preds, holdout_every=cfg.query.holdout_every,
                    backend=cfg.render.backend, weighted=not args.no_weighted)
    rows.append(mean_row(rows))
    print(format_table(rows))
    if any(math.isnan(r["iou_3d_weighted"]) for r in rows) and not args.no_weighted:
        print(f"({source.kind}: the visibility-weighted 3D IoU needs per-Gaussian blend weights, which this "
              "source does not give; shown as nan)")
    write_eval(Path(args.results) / "eval.parquet", rows)
    print(f"wrote {Path(args.results) / 'eval.parquet'}")
    return 0
