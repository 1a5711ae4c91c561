"""``qg query SCENE TEXT`` and ``qg batch SCENE --queries FILE``: retrieve 3D instances by text."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from qg_dist.cli.common import add_config_arg, beside, load_views, positive_int, resolve_config
from qg_dist.errors import QGInputError


def add_query_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cameras", help="Inria cameras.json (default: cameras.json beside the scene, else generated)")
    p.add_argument("--out", required=True, help="output folder: instances.parquet, <query>/instance_<rank>.ply, preview.png")
    p.add_argument("--segmenter", choices=["annotations", "masks", "grounded-sam", "none"])
    p.add_argument("--labels", help="annotations: labels.npy (default: beside the scene; a store carries its own)")
    p.add_argument("--instances", help="annotations: instances.json (default: beside the scene)")
    p.add_argument("--masks", help="masks: folder of <img_name>.png (or <query-slug>/<img_name>.png)")
    p.add_argument("--models", help="grounded-sam: local model folder (or QG_MODELS_DIR)")
    p.add_argument("--sam-model", metavar="DIR",
                   help="a SAM ONNX export (encoder.onnx, decoder.onnx; or QG_SAM_MODEL): used by grounded-sam in "
                        "place of a transformers SAM, and by --mask-model sam")
    p.add_argument("--mask-model", choices=["none", "sam"],
                   help="annotations: none (the true masks) or sam: each true mask replaced by the SAM mask of its "
                        "box (the evaluation arm 'perfect detector, real segmenter')")
    p.add_argument("--views", type=positive_int, help="use N evenly spaced query views (default: all non-held-out)")
    p.add_argument("--image-scale", type=float, default=1.0, metavar="F",
                   help="render the query views at F times the cameras' resolution (e.g. 0.5 for speed)")
    p.add_argument("--multi", action="store_true", help="return every matching instance ('car' -> every car)")
    p.add_argument("--cluster", choices=["multi-stage", "hdbscan", "none"], help="clustering (ablation)")
    p.add_argument("--no-fusion", action="store_true", help="skip temporal fusion (ablation)")
    p.add_argument("--no-completion", action="store_true", help="skip recall completion (ablation)")
    p.add_argument("--mask-dilate", type=int, metavar="PX")
    p.add_argument("--mask-erode", type=int, metavar="PX")
    p.add_argument("--mask-drop", type=float, metavar="P")
    p.add_argument("--mask-blobs", type=int, metavar="N")
    p.add_argument("--mask-seed", type=int, metavar="S")
    p.add_argument("--backend", choices=["cpu", "torch", "reference"], help="rasterizer backend")
    p.add_argument("--executor", choices=["local", "ray"],
                   help="local (in-process, default) or ray (tile actors; SCENE must be a tile store)")
    p.add_argument("--address", default=None, help="--executor ray: Ray address (auto, ray://HOST:10001, ...)")
    p.add_argument("--tile-cache-mb", type=float, metavar="MB",
                   help="STORE: most MB of loaded tiles, centres and labels kept between views (default 512; 0: none)")
    p.add_argument("--cache", metavar="DIR",
                   help="where rendered views and per-(query, view) candidates persist (default OUT/.qg-cache): "
                        "a killed job re-run with the same arguments resumes; other jobs pointing at the same "
                        "DIR start warm")
    p.add_argument("--view-batch", type=int, metavar="N",
                   help="views rendered, segmented and persisted together (default 8): the unit of resume")
    p.add_argument("--no-cache", action="store_true", help="keep views and candidates in memory only")
    add_config_arg(p)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("query", help="retrieve the 3D instance(s) a text describes", description=__doc__)
    p.add_argument("scene", help="scene file (.ply, compressed .ply, .splat, .spz) or tile store (qg tile)")
    p.add_argument("text", help='what to find, e.g. "red car"')
    add_query_args(p)
    p.set_defaults(run=run_query_cmd)
    b = sub.add_parser("batch", help="many queries on one scene, rendering each view once", description=__doc__)
    b.add_argument("scene", help="scene file or tile store")
    b.add_argument("--queries", required=True, help="text file, one query per line (blank lines and # comments skipped)")
    add_query_args(b)
    b.set_defaults(run=run_batch_cmd)


def query_config(args):
    """The config of a query job: --config, --set, then the flags."""
    return resolve_config(
        args,
        render={"backend": args.backend},
        query={"views": args.views, "cluster": args.cluster, "fusion": False if args.no_fusion else None,
               "completion": False if args.no_completion else None},
        segment={"segmenter": args.segmenter, "mask_model": args.mask_model,
                 "mask_dilate": args.mask_dilate, "mask_erode": args.mask_erode,
                 "mask_drop": args.mask_drop, "mask_blobs": args.mask_blobs, "mask_seed": args.mask_seed},
        run={"executor": args.executor, "view_batch": args.view_batch, "tile_cache_mb": args.tile_cache_mb},
    )


def open_session(args, *, text_segmenter: bool = True, resident: bool = False):
    """The QuerySession a qg query / qg batch / qg select / qg serve command line describes (everything
    checked first). ``text_segmenter=False``: none is made (qg select needs only the views); ``resident``:
    a session made to stay (every view in memory, qg_dist/run/resident.py)."""
    from qg_dist.run.cache import RunCache
    from qg_dist.run.segmenters import SegmenterInputs, make_segmenter, segmenter_key
    from qg_dist.run.session import QuerySession
    from qg_dist.sources import open_source

    cfg = query_config(args)
    if not 0 < args.image_scale <= 4:
        raise QGInputError(None, f"--image-scale must be in (0, 4], got {args.image_scale}")
    source = open_source(args.scene, cache_bytes=int(cfg.run.tile_cache_mb * (1 << 20)))
    if cfg.run.executor == "ray":
        source.tile_store_url()  # refused now, before any work, for a scene that is not a store
    cams = load_views(args.cameras or beside(args.scene, "cameras.json"), source, cfg.views)
    if args.image_scale != 1.0:
        cams = [c.scaled(args.image_scale) for c in cams]
    inputs = SegmenterInputs(labels=args.labels, instances=args.instances or beside(args.scene, "instances.json"),
                             masks_dir=args.masks, models_dir=args.models, sam_model=args.sam_model)
    run_cache, seg_key = None, ""
    if not args.no_cache:
        run_cache = RunCache(args.cache or Path(args.out) / ".qg-cache", source.identity(), backend=cfg.render.backend)
    seg = None
    if text_segmenter:
        seg = make_segmenter(cfg, source, inputs, store=None if run_cache is None else run_cache.embeddings)
    if run_cache is not None and seg is not None:
        seg_key = segmenter_key(cfg, inputs, source)
    return QuerySession(source, cams, cfg, seg, run_cache=run_cache, seg_key=seg_key, address=args.address,
                        resident=resident)


def _run(args, queries: list[str]) -> int:
    from qg_dist.run.session import summary_lines

    t0 = time.perf_counter()
    with open_session(args) as session:
        results, rows = session.run_batch(queries, args.out, multi=args.multi)
    for line in summary_lines(results):
        print(line)
    found = sum(1 for r in results if r.instances)
    print(f"{found}/{len(results)} queries found an instance; {len(rows)} row(s) in "
          f"{Path(args.out) / 'instances.parquet'} ({time.perf_counter() - t0:.1f} s)")
    return 0


def run_query_cmd(args) -> int:
    if not args.text.strip():
        raise QGInputError(None, "the query text is empty")
    return _run(args, [args.text])


def read_queries(path: str) -> list[str]:
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise QGInputError(path, "no such file") from None
    except UnicodeDecodeError:
        raise QGInputError(path, "not UTF-8 text") from None
    queries = [q.strip() for q in lines if q.strip() and not q.lstrip().startswith("#")]
    if not queries:
        raise QGInputError(path, "no queries (one per line)")
    return queries


def run_batch_cmd(args) -> int:
    return _run(args, read_queries(args.queries))
