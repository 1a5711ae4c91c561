"""Behaviour check for refactors: run the same jobs with two code trees and compare what users get.

    python bench/same_outputs.py run --code /work/baseline --data bench/out/same/data --out bench/out/same/old
    python bench/same_outputs.py run --code .              --data bench/out/same/data --out bench/out/same/new
    python bench/same_outputs.py compare bench/out/same/old bench/out/same/new

``run`` makes (once, with the given code) a labelled city, a tile store of it, and then through that code's
``qg``: a batch of queries on the scene and on the store (local and ``--executor ray``), a degraded-mask
batch, a ``--multi`` query, and npz renders of scene and store. ``compare`` checks that every query gives
the same Gaussian ids (instances.parquet: ids, ranks, scores) and that the renders have identical max-weight
ids and images within 1e-6. Exit 1 on any difference, with the first differences listed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def qg(code: Path, *args: str, env_extra: dict | None = None) -> float:
    env = dict(os.environ, PYTHONPATH=str(code.resolve()), **(env_extra or {}))
    t0 = time.perf_counter()
    # run from the code root: `python -m` puts the working folder first on sys.path
    r = subprocess.run([sys.executable, "-m", "qg_dist.cli.main", *args], env=env, capture_output=True, text=True,
                       cwd=code.resolve())
    if r.returncode:
        sys.exit(f"qg {' '.join(args)} failed ({r.returncode}):\n{r.stderr[-3000:]}")
    return time.perf_counter() - t0


def ensure_data(code: Path, data: Path, n: int) -> None:
    if not (data / "store.zarr").is_dir():
        data.mkdir(parents=True, exist_ok=True)
        qg(code, "synth", "city", "--gaussians", str(n), "--seed", "3", "--out", str(data / "city"),
           "--width", "480", "--height", "270", "--quiet")
        qg(code, "tile", str(data / "city" / "scene.ply"), "--out", str(data / "store.zarr"),
           "--max-per-tile", str(max(n // 12, 2000)), "--labels", str(data / "city" / "labels.npy"))
    inst = json.loads((data / "city" / "instances.json").read_text())["instances"]
    by_cat: dict = {}
    for i in inst:
        by_cat.setdefault(i["category"], []).append(i["text"])
    queries = [t for c in sorted(by_cat) for t in by_cat[c][:2]] + ["no such thing"]
    (data / "queries.txt").write_text("\n".join(queries) + "\n")


def run(args) -> None:
    code, data, out = Path(args.code).resolve(), Path(args.data).resolve(), Path(args.out).resolve()
    ensure_data(code, data, args.gaussians)
    out.mkdir(parents=True, exist_ok=True)
    city, store = data / "city", data / "store.zarr"
    common = ["--queries", str(data / "queries.txt"), "--no-cache"]
    st = ["--cameras", str(city / "cameras.json"), "--instances", str(city / "instances.json")]
    times = {}
    jobs = {
        "scene": ["batch", str(city / "scene.ply"), *common],
        "scene_degraded": ["batch", str(city / "scene.ply"), *common, "--mask-dilate", "4", "--mask-drop", "0.2",
                           "--mask-blobs", "2"],
        "scene_multi": ["query", str(city / "scene.ply"), "car", "--multi", "--no-cache"],
        "store": ["batch", str(store), *common, *st],
        "store_ray": ["batch", str(store), *common, *st, "--executor", "ray"],
    }
    for name, a in jobs.items():
        times[name] = qg(code, *a, "--out", str(out / name), env_extra={"RAY_ADDRESS": "local"})
    for name, src in (("render_scene", city / "scene.ply"), ("render_store", store)):
        times[name] = qg(code, "render", str(src), "--cameras", str(city / "cameras.json"), "--every", "5",
                         "--format", "npz", "--out", str(out / name))
    (out / "times.json").write_text(json.dumps(times, indent=1))
    print(json.dumps(times, indent=1))


def compare(args) -> None:
    import pyarrow.parquet as pq

    a, b = Path(args.a), Path(args.b)
    problems = []
    for pa_ in sorted(a.glob("*/instances.parquet")):
        job = pa_.parent.name
        pb = b / job / "instances.parquet"
        if not pb.is_file():
            problems.append(f"{job}: no instances.parquet in {b}")
            continue
        ta, tb = pq.read_table(pa_).to_pylist(), pq.read_table(pb).to_pylist()
        ka = {(r["query"], r["rank"]): r for r in ta}
        kb = {(r["query"], r["rank"]): r for r in tb}
        if set(ka) != set(kb):
            problems.append(f"{job}: rows differ: {sorted(set(ka) ^ set(kb))[:5]}")
        for k in sorted(set(ka) & set(kb)):
            ra, rb = ka[k], kb[k]
            if list(ra["gaussian_ids"]) != list(rb["gaussian_ids"]):
                problems.append(f"{job} {k}: {ra['n_gaussians']} vs {rb['n_gaussians']} Gaussians, ids differ")
            elif abs(ra["score"] - rb["score"]) > 1e-9:
                problems.append(f"{job} {k}: score {ra['score']} vs {rb['score']}")
        print(f"{job}: {len(ka)} rows compared")
    for da in sorted(a.glob("render_*")):
        db = b / da.name
        for fa in sorted(da.glob("*.npz")):
            fb = db / fa.name
            if not fb.is_file():
                problems.append(f"{da.name}/{fa.name}: missing in {b}")
                continue
            za, zb = np.load(fa), np.load(fb)
            if not np.array_equal(za["max_id"], zb["max_id"]):
                problems.append(f"{da.name}/{fa.name}: max_id differs at {(za['max_id'] != zb['max_id']).sum()} px")
            for k in ("rgb", "alpha", "depth", "max_weight"):
                d = float(np.abs(za[k].astype(np.float64) - zb[k]).max())
                if d > 1e-6:
                    problems.append(f"{da.name}/{fa.name}: {k} differs by {d:.3g}")
        print(f"{da.name}: {len(list(da.glob('*.npz')))} renders compared")
    ta_, tb_ = (json.loads((d / "times.json").read_text()) for d in (a, b))
    print("job seconds (a / b): " + ", ".join(f"{k} {ta_[k]:.1f}/{tb_.get(k, float('nan')):.1f}" for k in ta_))
    if problems:
        print(f"{len(problems)} difference(s):")
        for p in problems[:40]:
            print("  " + p)
        sys.exit(1)
    print("identical outputs")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--code", required=True, help="root of the code tree to run (its qg_dist is imported)")
    r.add_argument("--data", required=True)
    r.add_argument("--out", required=True)
    r.add_argument("--gaussians", type=int, default=120_000)
    r.set_defaults(fn=run)
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    c.set_defaults(fn=compare)
    args = p.parse_args()
    args.fn(args)


if __name__ == "__main__":
    main()
