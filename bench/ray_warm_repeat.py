"""Repeat the warm 10^7 queries of `bench/ray_query.py city` with a Ray head up (after that bench has run:
it leaves the run cache and the external masks in DATA/raybench_city_10000000).

  python bench/ray_warm_repeat.py [--data /tmp/qb] [--runs 3]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ray_query as rq  # noqa: E402

TEXT = "fountain in the park at the north-west corner of 3rd Street and Elm Avenue"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default="/tmp/qb")
    p.add_argument("--runs", type=int, default=3)
    a = p.parse_args()
    data = Path(a.data)
    work, d, store = data / "raybench_city_10000000", data / "city_10000000", data / "city_10000000.zarr"
    out = work / "repeat"
    with rq.RayHead(work) as head:
        time.sleep(5)
        com = ["--cameras", str(d / "cameras.json"), "--instances", str(d / "instances.json"), "--views", "16",
               "--image-scale", "0.5", "--executor", "ray", "--view-batch", "16", "--address", head.address,
               "--cache", str(work / "cache"), "--out", str(out)]
        for name, extra, text in (("new query, external masks", ["--segmenter", "masks", "--masks", str(work / "masks")],
                                   TEXT), ("building, candidates cached", [], "building")):
            for k in range(a.runs):
                subprocess.run(["rm", "-rf", str(out)], check=True)
                wall, _ = rq.run_child(rq.QG + ["query", str(store), text, *com, *extra], work / "repeat.log")
                inside = (work / "repeat.log").read_text().strip().splitlines()[-1].rsplit("(", 1)[-1].rstrip(")")
                print(f"{name}: run {k + 1}: {wall:.2f} s wall, {inside} inside qg")


if __name__ == "__main__":
    main()
