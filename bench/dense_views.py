"""Dense scenes seen from few views: 3D recall and precision per instance through the store (and Ray).

    python bench/dense_views.py --kind street --gaussians 1e7 --seed 23 --views 3 --res 1024 --executor ray
    python bench/dense_views.py --gaussians 1e6 --views 4 --res 768            # a quicker run

A labelled scene (``qg synth KIND``, seed 21 by default: a tuning seed, the completion hull was chosen on
it; ``--seed 23`` for a held-out figure) is tiled into a store; ``--views`` oblique aerial views
of the whole scene at ``--res`` x ``--res`` are generated (so every object is seen by at most that many query
views, as in a real capture). ``--kind city`` grows the city with N (an object keeps its ~2,700 Gaussians
for a car at any N: a larger city, not a denser one); ``--kind street`` keeps one layout at every N, so at
10^7 a car has ~30,000 Gaussians: the dense scene of the issue. An instance counts as seen by a view
when its true mask there covers at least ``--min-px`` pixels (64: 8 x 8; label channels rendered from the
store; an object whose centre is in the frame but which covers a few pixels or is hidden is not asked
for: no view shows it, and the report says how many were left out so). The seen instances, round robin
over the classes, are queried by their text through ``qg batch STORE`` (clean masks, ``--executor``), and
each result is scored in 3D against the labels: precision and recall of the id sets, per instance and per
class. The issue's bar: recall >= 0.70 at precision >= 0.90 per instance.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from qg_dist.cameras.generate import generate_views  # noqa: E402
from qg_dist.cameras.inria_json import write_cameras_json  # noqa: E402
from qg_dist.scene.io import load_scene  # noqa: E402
from qg_dist.render.channels import LabelSets, coverage_masks  # noqa: E402
from qg_dist.scene.labels import read_instances  # noqa: E402
from qg_dist.sources import open_source  # noqa: E402


def qg(*args: str) -> float:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "qg_dist.cli.main", *args], capture_output=True, text=True, cwd=ROOT)
    if r.returncode:
        sys.exit(f"qg {' '.join(args[:3])} ... failed ({r.returncode}):\n{r.stderr[-3000:]}")
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kind", choices=["city", "street", "indoor"], default="city")
    ap.add_argument("--min-px", type=int, default=64, help="true-mask pixels for a view to count as seeing an instance")
    ap.add_argument("--gaussians", type=float, default=1e7)
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--res", type=int, default=1024)
    ap.add_argument("--queries", type=int, default=24)
    ap.add_argument("--executor", choices=["local", "ray"], default="ray")
    ap.add_argument("--max-per-tile", type=int, default=250_000)
    ap.add_argument("--data", default=str(ROOT / "bench" / "out" / "dense"))
    ap.add_argument("--set", action="append", default=[], help="config overrides passed to qg batch")
    ap.add_argument("--out", help="append the markdown to this file")
    args = ap.parse_args()
    n = int(args.gaussians)
    d = Path(args.data) / f"{args.kind}-{n}-s{args.seed}"
    t_synth = t_tile = 0.0
    if not (d / "labels.npy").is_file():
        t_synth = qg("synth", args.kind, "--gaussians", str(n), "--seed", str(args.seed), "--out", str(d), "--quiet",
                     "--cameras", "16")
    store = d / "store.zarr"
    if not store.is_dir():
        t_tile = qg("tile", str(d / "scene.ply"), "--out", str(store), "--labels", str(d / "labels.npy"),
                    "--max-per-tile", str(args.max_per_tile))
    scene = load_scene(d / "scene.ply")
    labels = np.load(d / "labels.npy")
    pos = scene.positions
    del scene
    lo, hi = np.quantile(pos[::97], 0.01, axis=0), np.quantile(pos[::97], 0.99, axis=0)
    cams = generate_views("aerial", lo, hi, args.views, width=args.res, height=args.res, fov_deg=60.0)
    cams_path = d / f"aerial{args.views}-{args.res}.json"
    write_cameras_json(cams_path, cams)
    _, inst = read_instances(d / "instances.json")
    seen = []
    for i in inst:
        c = pos[labels == i.id].mean(axis=0)
        k = 0
        for cam in cams:
            x = np.asarray(cam.R) @ c + np.asarray(cam.t)
            if x[2] > 0.2 and 0 <= cam.fx * x[0] / x[2] + cam.ppx < cam.width and 0 <= cam.fy * x[1] / x[2] + cam.ppy < cam.height:
                k += 1
        if k:
            seen.append((i, k))
    by_cls: dict[str, list] = {}
    for i, k in seen:
        by_cls.setdefault(i.attributes.get("class", i.category), []).append(i)
    order = []  # round robin over the classes
    while any(by_cls.values()):
        for c in sorted(by_cls):
            if by_cls[c]:
                order.append(by_cls[c].pop(0))
    src = open_source(store).labelled(None)
    picked, hidden = [], 0
    for start in range(0, len(order), 32):  # label channels of 32 candidates per pass, until enough are seen
        chunk = order[start:start + 32]
        spec = LabelSets(tuple((i.id,) for i in chunk))
        px = np.zeros((len(cams), len(chunk)), np.int64)
        for v, cam in enumerate(cams):
            r = src.render(cam, channels=spec)
            px[v] = coverage_masks(r.feature, r.alpha, spec.n).sum(axis=(1, 2))
        for j, i in enumerate(chunk):
            k = int((px[:, j] >= args.min_px).sum())
            if k == 0:
                hidden += 1
            elif len(picked) < args.queries:
                picked.append((i, k))
        if len(picked) >= args.queries:
            break
    qfile = d / "queries.txt"
    qfile.write_text("\n".join(i.text for i, _ in picked) + "\n")
    out = d / f"out-{args.views}-{args.res}-{args.executor}"
    t_batch = qg("batch", str(store), "--queries", str(qfile), "--cameras", str(cams_path), "--instances",
                 str(d / "instances.json"), "--executor", args.executor, "--set", "query.holdout_every=0",
                 *[a for kv in args.set for a in ("--set", kv)], "--no-cache", "--out", str(out))
    import pyarrow.parquet as pq

    rows = pq.read_table(out / "instances.parquet").to_pylist()
    got: dict[str, np.ndarray] = {}
    for r in rows:
        got.setdefault(r["query"], []).append(np.asarray(r["gaussian_ids"], np.int64))
    lines = [f"## Dense {args.kind} seen from few views ({time.strftime('%Y-%m-%d')})", "",
             f"Command: `python bench/dense_views.py {' '.join(sys.argv[1:])}`. Machine: {platform.machine()}, "
             f"{os.cpu_count()} cores, Python {platform.python_version()}. {args.kind.title()} of {n:,} Gaussians (seed {args.seed}), "
             f"store {store.name}, {args.views} aerial views at {args.res}x{args.res}; `qg batch --executor "
             f"{args.executor}` of {len(picked)} queries: {t_batch:.0f} s (synth {t_synth:.0f} s, tile {t_tile:.0f} s "
             f"when made now). Seen: true mask >= {args.min_px} px in a view; {hidden} candidates (centre in a frame) "
             "that no view shows so were left out before enough seen ones were found.", "",
             "| query | class | views | GT | pred | precision | recall | bar met |", "|---|---|---:|---:|---:|---:|---:|---|"]
    stats = []
    for i, k in picked:
        gt = np.flatnonzero(labels == i.id)
        pred = np.unique(np.concatenate(got[i.text])) if i.text in got else np.zeros(0, np.int64)
        inter = len(np.intersect1d(gt, pred, assume_unique=True))
        p = inter / len(pred) if len(pred) else 0.0
        r = inter / len(gt)
        ok = p >= 0.9 and r >= 0.7
        stats.append((i.attributes.get("class", i.category), p, r, ok))
        lines.append(f"| {i.text[:44]} | {stats[-1][0]} | {k} | {len(gt):,} | {len(pred):,} | {p:.3f} | {r:.3f} | "
                     f"{'yes' if ok else 'no'} |")
    lines += ["", "| class | n | mean precision | mean recall | bar met |", "|---|---:|---:|---:|---:|"]
    for c in sorted({s[0] for s in stats}):
        s = [x for x in stats if x[0] == c]
        lines.append(f"| {c} | {len(s)} | {np.mean([x[1] for x in s]):.3f} | {np.mean([x[2] for x in s]):.3f} | "
                     f"{sum(x[3] for x in s)}/{len(s)} |")
    lines.append(f"| **all** | {len(stats)} | **{np.mean([x[1] for x in stats]):.3f}** | "
                 f"**{np.mean([x[2] for x in stats]):.3f}** | **{sum(x[3] for x in stats)}/{len(stats)}** |")
    run = json.loads((out / "run.json").read_text())
    lines += ["", f"run.json executor: {json.dumps(run.get('executor', {}))[:400]}", ""]
    text = "\n".join(lines)
    print(text)
    if args.out:
        with open(args.out, "a") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
