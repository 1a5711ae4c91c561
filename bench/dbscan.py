"""Grid DBSCAN: the per-cell kernels (the default) against the per-point ones (their reference), warm.

    python bench/dbscan.py                 # the reducer's three passes on building-like surfaces, 3 sizes
    python bench/dbscan.py --md FILE       # also append the table (command, machine, date) to FILE

The inputs are what the reducer clusters for a building text on the 10^6 city (a shell of walls and a roof
seen from many views, plus scattered noise: 30k-45k points), with the reducer's default parameters: phase 1
at the k-NN eps, phase 2 at half of it (few core points), phase 3 at the strict quantile's eps. Each (input, kernels) is timed
``--repeats`` times after one warm-up run; the median is reported, and the labels of the two are checked
equal.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from hostinfo import load, machine  # noqa: E402

from qg_dist.query.cluster import ClusterParams, knn_scale  # noqa: E402
from qg_dist.query.dbscan import dbscan  # noqa: E402


def building(n: int, rng: np.random.Generator) -> np.ndarray:
    """A 20 x 14 x 40 m box shell (4 walls, a roof), n points, 5 % of them noise around it."""
    w, d, h = 20.0, 14.0, 40.0
    areas = np.array([w * h, w * h, d * h, d * h, w * d])
    face = rng.choice(5, size=int(n * 0.95), p=areas / areas.sum())
    u, v = rng.uniform(0, 1, (2, len(face)))
    pts = np.zeros((len(face), 3))
    for f, (x, y, z) in enumerate([(u * w, 0 * u, v * h), (u * w, d + 0 * u, v * h), (0 * u, u * d, v * h),
                                   (w + 0 * u, u * d, v * h), (u * w, v * d, h + 0 * u)]):
        m = face == f
        pts[m] = np.c_[x[m], y[m], z[m]]
    pts += rng.normal(0, 0.03, pts.shape)
    noise = rng.uniform([-5, -5, 0], [w + 5, d + 5, h + 5], (n - len(pts), 3))
    return np.concatenate([pts, noise])


def timed(pts, eps, ms, kernels, repeats):
    dbscan(pts, eps, ms, kernels=kernels)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        labels = dbscan(pts, eps, ms, kernels=kernels)
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), labels


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="30000,45000,300000")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--md")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    lines = [f"`python bench/dbscan.py {' '.join(sys.argv[1:])}`".replace(" `", "`") + f" — "
             f"{time.strftime('%Y-%m-%d %H:%M')} UTC, {machine()}, load {load()} at the start", "",
             "| points | pass | eps | min_samples | clustered | per point (reference) | per cell | speed-up |",
             "|---:|---|---:|---:|---:|---:|---:|---:|"]
    for n in [int(float(s)) for s in args.sizes.split(",")]:
        pts = building(n, rng)
        p = ClusterParams.of()  # the reducer's defaults
        eps1 = knn_scale(pts, p.knn_k, p.eps_quantile)
        eps3 = knn_scale(pts, p.knn_k, p.strict_quantile)
        for name, eps, ms in (("phase 1", eps1, p.min_samples), ("phase 2", p.split_factor * eps1, p.min_samples),
                              ("phase 3", eps3, p.strict_min_samples)):
            t_ref, l_ref = timed(pts, eps, ms, "points", args.repeats)
            t_new, l_new = timed(pts, eps, ms, "cells", args.repeats)
            if not np.array_equal(l_ref, l_new):
                raise SystemExit(f"labels differ at n={n} {name}")
            core = float(np.mean(l_new >= 0))
            lines.append(f"| {n:,} | {name} | {eps:.3f} | {ms} | {core:.2f} | {1e3 * t_ref:.1f} ms | "
                         f"{1e3 * t_new:.1f} ms | {t_ref / t_new:.1f}x |")
            print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    print(text)
    if args.md:
        with open(args.md, "a") as f:
            f.write("\n" + text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
