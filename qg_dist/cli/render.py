"""``qg render SCENE --cameras CAMS.json --out DIR [--format png|npz]``: images and max-weight maps per view.

SCENE may be a tile store (``qg tile``): each view is then rendered through its tiles (sort-last, exact
with ghost copies; tiles outside the view are skipped unread) with at most ``--tile-cache-mb`` of loaded
tiles kept between views, so memory is bounded by the tile budget, not the scene. Ids in ``max_id`` are
input vertex ids either way."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from tqdm import tqdm

from qg_dist.cli.common import add_config_arg, load_views, resolve_config
from qg_dist.errors import QGInputError
from qg_dist.util.atomic import atomic_path
from qg_dist.util.images import contact_sheet, save_png


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="render views: PNG images or NPZ with rgb, alpha, depth, max_id, max_weight",
                       description=__doc__)
    p.add_argument("scene", help="scene file (.ply, compressed .ply, .splat, .spz) or tile store (qg tile)")
    p.add_argument("--cameras", help="Inria cameras.json; without it, views are generated around the scene")
    p.add_argument("--out", required=True, help="output folder: <img_name>.png or <img_name>.npz per view")
    p.add_argument("--format", choices=["png", "npz"], help="output format (default from config: png)")
    p.add_argument("--backend", choices=["cpu", "torch", "reference"], help="rasterizer backend")
    p.add_argument("--device", help="torch device for --backend torch (cpu, cuda)")
    p.add_argument("--every", type=int, default=1, metavar="K", help="render every K-th camera only")
    p.add_argument("--scale", type=float, default=1.0, help="resolution factor applied to every camera")
    p.add_argument("--contact-sheet", metavar="PNG", help="also write an overview sheet of all rendered views")
    p.add_argument("--tile-cache-mb", type=float, default=256, metavar="MB",
                   help="STORE: most MB of loaded tiles kept between views (default 256; 0: none; none kept "
                        "for a single view, which reads each tile once)")
    add_config_arg(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from qg_dist.sources import open_source

    cfg = resolve_config(args, render={"format": args.format, "backend": args.backend, "device": args.device})
    if args.every < 1:
        raise QGInputError(None, f"--every must be >= 1, got {args.every}")
    if args.scale <= 0:
        raise QGInputError(None, f"--scale must be > 0, got {args.scale}")
    if args.tile_cache_mb < 0:
        raise QGInputError(None, f"--tile-cache-mb must be >= 0, got {args.tile_cache_mb}")
    cams = load_views(args.cameras, None, cfg.views)[:: args.every] if args.cameras else None
    # one view reads each tile once: a cache would only hold memory (peak RSS flat in N, BENCHMARKS.md)
    keep = 0 if cams is not None and len(cams) == 1 else int(args.tile_cache_mb * (1 << 20))
    source = open_source(args.scene, cache_bytes=keep)
    if cams is None:
        cams = load_views(None, source, cfg.views)[:: args.every]
    if args.scale != 1.0:
        cams = [c.scaled(args.scale) for c in cams]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    thumbs = []
    device = cfg.render.device if cfg.render.backend == "torch" else None
    stats: dict = {}
    tiles_total = tiles_rendered = 0
    for cam in tqdm(cams, desc="render", unit="view"):
        res = source.render(cam, backend=cfg.render.backend, device=device, background=cfg.render.background,
                            stats=stats)
        tiles_total += stats.get("tiles", 0)
        tiles_rendered += stats.get("rendered", 0)
        if cfg.render.format == "png":
            save_png(out / f"{cam.name}.png", res.rgb)
        else:
            with atomic_path(out / f"{cam.name}.npz", suffix=".npz") as tmp:
                np.savez_compressed(tmp, rgb=res.rgb, alpha=res.alpha, depth=res.depth,
                                    max_id=res.max_id.astype(np.int64), max_weight=res.max_weight)
        if args.contact_sheet:
            thumbs.append(res.rgb)
    if args.contact_sheet:
        save_png(args.contact_sheet, contact_sheet(thumbs, [c.name for c in cams]))
    extra = ""
    if tiles_total:
        extra = (f"; {tiles_rendered}/{tiles_total} tile renders, {1 - tiles_rendered / tiles_total:.1%} culled, "
                 f"{stats['tile_reads']} tile reads")
    print(f"rendered {len(cams)} view(s) of {len(source):,} Gaussians to {out}/ ({cfg.render.format}{extra})")
    return 0
