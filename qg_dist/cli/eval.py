"""``qg eval SCENE --labels L.npy --instances I.json --cameras CAMS.json --results DIR``: IoU table."""

from __future__ import annotations

import argparse
from pathlib import Path

from qg_dist.cli.common import add_config_arg, resolve_config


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
    from qg_dist.errors import QGInputError
    from qg_dist.evaluate.report import evaluate, format_table, mean_row, predictions_by_query, write_eval
    from qg_dist.query.session import default_beside
    from qg_dist.scene.labels import read_instances, read_labels

    from qg_dist.cli.common import open_scene_or_store
    from qg_dist.store.reader import TileStore

    cfg = resolve_config(args)
    beside = str(args.scene).rstrip("/")
    scene = open_scene_or_store(args.scene)
    is_store = isinstance(scene, TileStore)
    labels_p = None if is_store else (args.labels or default_beside(beside, "labels.npy"))
    inst_p = args.instances or default_beside(beside, "instances.json")
    cams_p = args.cameras or default_beside(beside, "cameras.json")
    needed = (("--instances", inst_p), ("--cameras", cams_p)) + (() if is_store else (("--labels", labels_p),))
    for flag, val in needed:
        if not val:
            raise QGInputError(args.scene, f"{flag} not given and none beside the scene")
    if is_store and args.labels:
        raise QGInputError(args.labels, "a store carries its labels (qg tile --labels): drop --labels")
    if is_store and not scene.has_labels:
        raise QGInputError(args.scene, "qg eval on a store needs labels in it (import with qg tile --labels L.npy)")
    preds = predictions_by_query(Path(args.results) / "instances.parquet")
    labels = None if is_store else read_labels(labels_p, len(scene))
    _, instances = read_instances(inst_p)
    rows = evaluate(scene, labels, instances, read_cameras_json(cams_p), preds,
                    holdout_every=cfg.query.holdout_every, backend=cfg.render.backend, weighted=not args.no_weighted)
    rows.append(mean_row(rows))
    print(format_table(rows))
    if is_store:
        print("(store: the visibility-weighted 3D IoU needs the monolithic scene; shown as nan)")
    write_eval(Path(args.results) / "eval.parquet", rows)
    print(f"wrote {Path(args.results) / 'eval.parquet'}")
    return 0
