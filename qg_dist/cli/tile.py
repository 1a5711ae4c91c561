"""``qg tile SCENE --out STORE.zarr [--max-per-tile K] [--labels L.npy] [--executor ray]``: cut a scene into a
kd-tree tile store.

The import is out of core: it streams the scene twice (a sample and the bounds, then every row into the
spill of its kd subtree, a "part" of about --part-rows Gaussians) and builds and writes one part at a time,
so its memory does not grow with the scene. With --executor ray the parts are Ray tasks (one per part,
--address names the cluster); every worker must reach SCENE and STORE by the same names (a shared folder
or an fsspec URL). It writes STORE.zarr.partial/ and renames it when complete; re-running an interrupted
import resumes it. STORE may be an fsspec URL (s3://bucket/city.zarr, with --storage-option KEY=VALUE for
credentials or endpoints).
"""

from __future__ import annotations

import argparse
import json

from qg_dist.errors import QGInputError


def add_parser(sub: argparse._SubParsersAction) -> None:
    from qg_dist.store.partition import DEFAULT_PART_ROWS
    from qg_dist.store.schema import DEFAULT_MAX_PER_TILE
    from qg_dist.store.writer import DEFAULT_BLOCK

    p = sub.add_parser("tile", help="cut a scene into a tiled zarr v3 store (kd-tree tiles of at most K Gaussians)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scene", help="scene file (.ply, compressed .ply, .splat, .spz)")
    p.add_argument("--out", required=True, metavar="STORE", help="store to write: a folder (STORE.zarr) or an fsspec URL")
    p.add_argument("--max-per-tile", type=int, default=DEFAULT_MAX_PER_TILE, metavar="K",
                   help=f"most Gaussians in one tile (default {DEFAULT_MAX_PER_TILE:,}: renders in ~0.5 GB)")
    p.add_argument("--labels", metavar="NPY", help="labels.npy (int32 per Gaussian, file order) to store per tile")
    p.add_argument("--block-size", type=int, default=DEFAULT_BLOCK, metavar="N",
                   help=f"Gaussians read per block (memory ~ 4 x 250 N bytes at SH degree 3; "
                        f"default {DEFAULT_BLOCK:,})")
    p.add_argument("--part-rows", type=int, default=DEFAULT_PART_ROWS, metavar="N",
                   help=f"Gaussians per kd subtree built in one task (at most 2N; memory ~60 bytes each; "
                        f"default {DEFAULT_PART_ROWS:,})")
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="run the per-part tasks in this process (local) or as Ray tasks (ray)")
    p.add_argument("--address", default=None,
                   help="--executor ray: Ray address (auto, ray://HOST:10001, ...); default: the Ray job's "
                        "cluster (RAY_ADDRESS), else a new local Ray")
    p.add_argument("--overwrite", action="store_true", help="replace an existing store")
    p.add_argument("--storage-option", action="append", default=[], metavar="KEY=VALUE",
                   help="fsspec option for a URL store (value parsed as JSON when it can be); repeatable")
    p.set_defaults(run=run)


def parse_storage_options(items: list[str]) -> dict:
    opts = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise QGInputError(None, f"--storage-option expects KEY=VALUE, got {item!r}")
        try:
            opts[key] = json.loads(value)
        except ValueError:
            opts[key] = value
    return opts


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from qg_dist.store.executors import make_executor
    from qg_dist.store.writer import import_scene

    if args.max_per_tile < 1:
        raise QGInputError(None, f"--max-per-tile must be >= 1, got {args.max_per_tile}")
    if args.block_size < 1:
        raise QGInputError(None, f"--block-size must be >= 1, got {args.block_size}")
    if args.part_rows < 1:
        raise QGInputError(None, f"--part-rows must be >= 1, got {args.part_rows}")
    if args.address and args.executor != "ray":
        raise QGInputError(None, "--address needs --executor ray")
    executor = make_executor(args.executor, address=args.address)
    bars: dict[str, tqdm] = {}
    stages = {"plan": "pass 1 (sample)", "partition": "pass 2 (parts)", "tiles": "tiles", "index": "index"}

    def progress(stage: str, rows: int) -> None:
        if stage not in bars:
            for b in bars.values():
                b.close()
            bars[stage] = tqdm(desc=stages.get(stage, stage), unit=" Gaussians", unit_scale=True, leave=False)
        bars[stage].update(rows)

    try:
        res = import_scene(args.scene, args.out, max_per_tile=args.max_per_tile, labels=args.labels,
                           block_size=args.block_size, overwrite=args.overwrite,
                           storage_options=parse_storage_options(args.storage_option) or None, progress=progress,
                           executor=executor, part_rows=args.part_rows)
    finally:
        for b in bars.values():
            b.close()
    if res.status == "up to date":
        print(f"{res.url}: up to date ({res.n_gaussians:,} Gaussians in {res.n_tiles} tiles)")
    else:
        extra = f", {res.resumed_tiles} tile(s) kept from the interrupted run" if res.resumed_tiles else ""
        parts = f", {res.n_parts} parts on {executor.name}" if res.n_parts > 1 else ""
        print(f"tiled {res.n_gaussians:,} Gaussians into {res.n_tiles} tiles of <= {res.max_per_tile:,} "
              f"in {res.url} ({res.seconds:.1f} s{parts}{extra})")
    return 0
