"""Warm queries on a resident session (what ``qg serve`` holds), in process, from the tree it runs in.

    python bench/resident.py --data bench/out/city1m --reps 5            # each query 5 times, candidates kept
    python bench/resident.py --data bench/out/city1m --reps 5 --fresh    # each time a new query: candidates made afresh
    (cd OLD_TREE && python /path/to/bench/resident.py --data ...)        # the same on another checkout, to pair

Opens the session ``qg serve SCENE --cache DATA/serve-bench/cache`` would (the run cache of bench/serve.py),
warms it (every view, the vocabulary's label channels) and times ``session.query`` for a fixed list of category
and single queries: the median and minimum of ``--reps``, the completion stage, and a digest of the answer
(ids and scores), so two codes can be checked to give the same answers. Prints one line per query.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.getcwd())  # the tree it is run from: pair two checkouts with one script

from qg_dist.cli.main import build_parser  # noqa: E402
from qg_dist.cli.query import open_session  # noqa: E402

QUERIES = [("building", True), ("tree", True), ("car", True), ("street lamp", True), ("tall white building", False),
           ("red bus", False)]


def digest(res) -> str:
    h = hashlib.sha1()
    for inst in res.instances:
        h.update(np.asarray(inst.ids, np.int64).tobytes())
        h.update(repr(inst.score).encode())
    return h.hexdigest()[:12]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="a qg synth folder (scene.ply, labels.npy, instances.json)")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--fresh", action="store_true", help="drop the kept candidates before every query")
    args = ap.parse_args()
    d = args.data
    cli = build_parser().parse_args(["serve", f"{d}/scene.ply", "--token-file", os.devnull, "--out",
                                     f"{d}/serve-bench/out", "--cache", f"{d}/serve-bench/cache"])
    s = open_session(cli, resident=True)
    t0 = time.perf_counter()
    s.warm(progress=False)
    for i in s.view_indices():
        s.view_totals(s.view(i))
    tree = os.path.basename(os.getcwd())
    print(f"{tree}: warm-up {time.perf_counter() - t0:.1f} s", flush=True)
    for text, multi in QUERIES:  # kernels loaded, first touches made
        s.query(text, multi=multi)
    for text, multi in QUERIES:
        ts = []
        for _ in range(args.reps):
            if args.fresh:
                s.lifter.forget()
            t0 = time.perf_counter()
            res = s.query(text, multi=multi)
            ts.append(time.perf_counter() - t0)
        t = res.timings
        print(f"{tree} {text!r} multi={multi}: median {statistics.median(ts):.3f} s, min {min(ts):.3f} s, "
              f"lift {t.get('lift', 0):.3f}, completion {t.get('completion', 0):.3f}, digest {digest(res)}", flush=True)
    s.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
