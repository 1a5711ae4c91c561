"""``qg synth city|indoor|street``: write a labelled synthetic 3DGS scene (scene.ply, labels.npy, instances.json,
cameras.json) into a folder."""

from __future__ import annotations

import argparse
import os
import time

from qg_dist.errors import QGInputError

KINDS = ("city", "indoor", "street")  # qg_dist.synth.build.KINDS (not imported here: keeps `qg --help` fast)


def _count(text: str) -> int:
    """Integers with optional scientific notation or separators: 1000000, 1e6, 1_000_000."""
    try:
        v = float(text.replace("_", "").replace(",", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if v != int(v):
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}")
    return int(v)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "synth", help="write a labelled synthetic scene (city, indoor or street)",
        description="Write a labelled synthetic 3DGS scene: DIR/scene.ply (Inria PLY, exactly N Gaussians in "
                    "shuffled order), DIR/labels.npy (int32 instance id per Gaussian, -1 background), "
                    "DIR/instances.json and DIR/cameras.json (Inria). Same arguments, same bytes.")
    p.add_argument("kind", choices=list(KINDS),
                   help="city: street grid growing with N; indoor: room with a table of small objects; street: one "
                        "street and a crossing avenue, the same at every N (sparse at small N: at 60k a car gets "
                        "~200 Gaussians, a street lamp ~70)")
    p.add_argument("--gaussians", "-n", type=_count, required=True, metavar="N",
                   help="number of Gaussians (1e3 .. 2^31-1; e.g. 1e6)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created; files in it are replaced)")
    p.add_argument("--sh-degree", type=int, default=0, choices=range(4), metavar="D", help="SH degree 0..3 "
                                                                                         "(default 0)")
    p.add_argument("--width", type=int, default=None, help="image width (default 960 city, 800 indoor, 640 street)")
    p.add_argument("--height", type=int, default=None, help="image height (default 540 city, 600 indoor, "
                                                            "480 street)")
    p.add_argument("--cameras", type=int, default=None, metavar="K",
                   help="about how many views (default: 16 + 12 per city block, 48 indoor, 72 street); more are "
                        "added where an instance would be seen by fewer than 3 query views or lack a held-out "
                        "view")
    p.add_argument("--bucket-mb", type=float, default=128.0,
                   help="memory for one shuffle bucket in MiB (bounds peak memory; default 128)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar or summary")
    p.set_defaults(run=run)


def run(args) -> int:
    from qg_dist.synth.build import check_args, synth_scene

    out = args.out
    if os.path.exists(out) and not os.path.isdir(out):
        raise QGInputError(out, "exists and is not a folder")
    for name, v in (("--width", args.width), ("--height", args.height), ("--cameras", args.cameras)):
        if v is not None and v < 1:
            raise QGInputError(None, f"{name} must be >= 1, got {v}")
    if args.bucket_mb <= 0:
        raise QGInputError(None, f"--bucket-mb must be > 0, got {args.bucket_mb}")
    try:
        check_args(args.kind, args.gaussians, args.seed, args.sh_degree)
    except ValueError as exc:
        raise QGInputError(None, str(exc)) from None
    t0 = time.perf_counter()
    plan = synth_scene(args.kind, args.gaussians, args.seed, out, sh_degree=args.sh_degree, width=args.width,
                       height=args.height, n_cameras=args.cameras, bucket_bytes=int(args.bucket_mb * (1 << 20)),
                       progress=not args.quiet)
    if not args.quiet:
        r = plan.report
        print(f"{out}: {plan.n} Gaussians, {len(plan.layout.instances)} instances, {r['cameras']} cameras "
              f"({r['targeted_views']} targeted); every instance in >= {r['min_views']} views "
              f"(>= {r['min_query_views']} query), {r['without_heldout_view']} without a held-out view; "
              f"{time.perf_counter() - t0:.1f} s")
    return 0
