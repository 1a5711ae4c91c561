"""Box queries on centres in memory: the grid (qg_dist/query/box_index.py) against the full scan, warm.

    python bench/box_query.py --data bench/out/city1m            # the 10^6 city, and it copied 10x (10^7)
    python bench/box_query.py --data DIR --copies 1 10 --md FILE  # also append the table to FILE

The boxes are completion's (qg_dist/query/complete.py) for every labelled instance of the city: its centres'
box grown by the margin completion uses at its defaults (resolution 96, dilation 1). "x10" lays ten copies of
the city side by side along x (10^7 centres, each box asked in the first copy). Reported per box: the median
over all boxes of the scan (``_box_mask``, both cores) and of the grid; the grid's build once; ids checked
equal for every box.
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

from qg_dist.query.box_index import BoxIndex  # noqa: E402
from qg_dist.query.positions import _box_mask  # noqa: E402
from qg_dist.scene.io import load_scene  # noqa: E402


def boxes_of(pts: np.ndarray, labels: np.ndarray, resolution: int = 96, dilate: int = 1) -> list:
    out = []
    order = np.argsort(labels, kind="stable")
    lab = labels[order]
    for k in np.unique(lab[lab >= 0]):
        p = pts[order[np.searchsorted(lab, k):np.searchsorted(lab, k, side="right")]].astype(np.float64)
        lo, hi = p.min(axis=0), p.max(axis=0)
        margin = (dilate + 1) * max(float((hi - lo).max()) / resolution, 1e-6)
        out.append((lo - margin, hi + margin))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(ROOT / "bench/out/city1m"))
    ap.add_argument("--copies", type=int, nargs="+", default=[1, 10])
    ap.add_argument("--md")
    args = ap.parse_args()
    scene = load_scene(Path(args.data) / "scene.ply")
    labels = np.load(Path(args.data) / "labels.npy")
    base = np.ascontiguousarray(scene.positions, np.float32)
    width = float(base[:, 0].max() - base[:, 0].min()) + 1.0
    boxes = boxes_of(base, labels)
    lines = [f"`python bench/box_query.py {' '.join(sys.argv[1:])}` — {time.strftime('%Y-%m-%d %H:%M')} UTC, "
             f"{machine()}, load {load()}; {len(boxes)} boxes (completion's, one per labelled instance)", "",
             "| centres | grid build s | grid MiB | scan ms / box (median) | grid ms / box (median) | speed-up | "
             "centres kept / box (median) |", "|---|---|---|---|---|---|---|"]
    for copies in args.copies:
        pts = base if copies == 1 else np.ascontiguousarray(
            np.concatenate([base + np.float32([i * width, 0, 0]) for i in range(copies)]))
        BoxIndex(pts[:1000])  # compiled
        t0 = time.perf_counter()
        index = BoxIndex(pts)
        build = time.perf_counter() - t0
        scan, grid, kept = [], [], []
        for lo, hi in boxes:
            _box_mask(pts, lo, hi)
            t0 = time.perf_counter()
            want = np.flatnonzero(_box_mask(pts, lo, hi))
            t1 = time.perf_counter()
            got = index.in_box(lo, hi)
            t2 = time.perf_counter()
            if got is None:
                continue
            if not np.array_equal(got, want):
                raise SystemExit(f"grid and scan differ on box {lo}..{hi}")
            scan.append(t1 - t0)
            grid.append(t2 - t1)
            kept.append(len(want))
        ms, mg = statistics.median(scan) * 1e3, statistics.median(grid) * 1e3
        lines.append(f"| {len(pts):,} | {build:.3f} | {index.nbytes / 2**20:.0f} | {ms:.2f} | {mg:.3f} | {ms / mg:.0f}x | "
                     f"{int(statistics.median(kept)):,} |")
    print("\n".join(lines))
    if args.md:
        with open(args.md, "a") as fh:
            fh.write("\n" + "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
