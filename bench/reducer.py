"""The reducer of warm category queries, in process: seconds per stage and a digest of the answer's ids.

    python bench/reducer.py --data bench/out/city1m                       # building, tree, car, bench; multi
    python bench/reducer.py --data bench/out/city1m --texts "tall white building" --single --md out.md
    PYTHONPATH=/path/to/other/checkout python bench/reducer.py ...        # the same with other code

Opens the query session ``qg serve`` keeps (resident: every query view rendered once, with the label
channels of the city's texts; ``DATA/serve-bench/cache`` when ``bench/serve.py`` made it, else a cache of
its own), then asks each text ``--repeats`` times and reports the best time with the reducer's
split (lift, fusion, cluster, consistency, completion) and a sha1 of the instances (ids and scores, in
rank order). Two code trees give the same answers when their digests are equal; the timings are what
``POST /api/query`` costs before its JSON.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CODE = os.environ.get("PYTHONPATH", "").split(os.pathsep)[0] or str(ROOT)  # PYTHONPATH: another checkout
sys.path.insert(0, CODE)

from hostinfo import load, machine, report  # noqa: E402
from qg_dist.cli.main import build_parser  # noqa: E402
from qg_dist.cli.query import open_session  # noqa: E402
from qg_dist.serve.service import Service  # noqa: E402

STAGES = ("lift", "fusion", "cluster", "consistency", "completion")


def digest(res) -> str:
    h = hashlib.sha1()
    for inst in res.instances:
        h.update(np.asarray(inst.ids, np.int64).tobytes())
        h.update(np.float64(inst.score).tobytes())
    return h.hexdigest()[:12]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="bench/out/city1m", help="a `qg synth city` folder (scene.ply, ...)")
    ap.add_argument("--texts", nargs="+", default=["building", "tree", "car", "bench"])
    ap.add_argument("--single", action="store_true", help="one instance per text (default: every one, multi)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--md", help="append the table to this markdown file")
    args = ap.parse_args()
    data = Path(args.data)
    cache = data / "serve-bench" / "cache"
    cache = cache if cache.is_dir() else data / "reducer-bench" / "cache"
    sargs = build_parser().parse_args(["serve", str(data / "scene.ply"), "--port", "1", "--token-file",
                                       os.devnull, "--out", str(data / "reducer-bench" / "out"),
                                       "--cache", str(cache)])
    t0 = time.perf_counter()
    session = open_session(sargs, resident=True)
    Service(session, None, sargs.out).warm_up()  # what qg serve does before it answers: views, their totals
    print(f"session warm in {time.perf_counter() - t0:.0f} s", flush=True)
    multi = not args.single
    lines = [f"`python bench/reducer.py {' '.join(sys.argv[1:])}` — {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
             f"{machine()}; load {load()}; code {CODE}", "",
             "| text | instances | best of %d | %s | digest |" % (args.repeats, " | ".join(STAGES)),
             "|---|---|---|" + "---|" * len(STAGES) + "---|"]
    for text in args.texts:
        best = None
        for _ in range(args.repeats):
            t1 = time.perf_counter()
            res = session.query(text, multi=multi)
            dt = time.perf_counter() - t1
            if best is None or dt < best[0]:
                best = (dt, dict(res.timings), res)
        dt, tm, res = best
        row = (f"| {text} | {len(res.instances)} | {dt:.3f} s | "
               + " | ".join(f"{tm.get(s, 0.0):.3f}" for s in STAGES) + f" | `{digest(res)}` |")
        print(row, flush=True)
        lines.append(row)
    lines.append("")
    report("\n".join(lines), args.md)


if __name__ == "__main__":
    main()
