"""Retrieval quality and speed benchmarks (issue: retrieval pipeline). Writes markdown tables to stdout.

  python bench/query.py quality --gaussians 1e6 --queries 16 --data bench/out/city6
      mean 2D IoU (held-out views) with clean and degraded masks, per stage (raw lifting -> purity -> fusion
      -> clustering -> completion), the clustering ablation and the paper's robustness study.
  python bench/query.py speed --gaussians 1e5 --data bench/out/indoor5
      cold `qg query` (new process) on an indoor scene, 24 views at 512x512, and `qg batch` of 20 queries.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from qg_dist.cameras.inria_json import read_cameras_json  # noqa: E402
from qg_dist.cli.demo import pick_queries  # noqa: E402
from qg_dist.config import QueryConfig  # noqa: E402
from qg_dist.evaluate.metrics import iou_2d  # noqa: E402
from qg_dist.config import Config  # noqa: E402
from qg_dist.executors.local import LocalExecutor  # noqa: E402
from qg_dist.query.candidates import ViewCandidates, ViewTotals  # noqa: E402
from qg_dist.query.lift import auto_band  # noqa: E402
from qg_dist.query.pipeline import reduce_query  # noqa: E402
from qg_dist.query.views import is_held_out, query_view_indices  # noqa: E402
from qg_dist.scene.io import load_scene  # noqa: E402
from qg_dist.scene.labels import read_instances, read_labels  # noqa: E402
from qg_dist.segment.annotations import AnnotationSegmenter, match_instances  # noqa: E402
from qg_dist.segment.base import SegView  # noqa: E402
from qg_dist.segment.degrade import Degradation  # noqa: E402
from qg_dist.sources import MemorySource  # noqa: E402
from hostinfo import machine  # noqa: E402

DEGRADED = Degradation(dilate=4, drop=0.2, blobs=2, seed=0)


def ensure_scene(kind: str, n: int, data: Path, **kw) -> Path:
    if not (data / "instances.json").is_file():
        from qg_dist.synth.build import synth_scene

        synth_scene(kind, n, 0, data, progress=True, **kw)
    return data


def quality(args) -> None:
    data = ensure_scene("city", int(args.gaussians), Path(args.data))
    scene = load_scene(data / "scene.ply")
    labels = read_labels(data / "labels.npy", len(scene))
    _, inst = read_instances(data / "instances.json")
    cams = read_cameras_json(data / "cameras.json")
    queries = pick_queries([dataclasses.asdict(i) for i in inst], args.queries)
    held = [c for i, c in enumerate(cams) if is_held_out(i, 8)]
    seen = {q: len(match_instances(inst, q)) for q in queries}
    source = MemorySource(scene, data / "scene.ply", labels=labels)
    seg = AnnotationSegmenter(inst)
    spec = seg.channels(queries)
    t0 = time.perf_counter()
    views = LocalExecutor(source, Config()).render_views(cams, query_view_indices(len(cams)), channels=spec)
    for v in views:  # the label channels rode along with the image render
        seg.accept(v.name, spec, v.channel_masks)
    t_render = time.perf_counter() - t0
    sviews = [SegView(v.name, v.rgb, v.camera, v.index) for v in views]
    gts = {q: np.flatnonzero(np.isin(labels, match_instances(inst, q))) for q in queries}
    print(f"## Retrieval quality: city, {len(scene):,} Gaussians, {len(queries)} queries, {len(views)} query views, "
          f"{len(held)} held-out views\n")
    print(f"Machine: {machine()}, {time.strftime('%Y-%m-%d')}. Command: `python bench/query.py quality --gaussians {args.gaussians:g} "
          f"--queries {args.queries}`. Render of the query views (label channels in the same pass) {t_render:.1f} s.\n")
    print("Queries: " + ", ".join(f'"{q}"' for q in queries) + "\n")

    totals = {v.index: ViewTotals.of_view(v, source.positions) for v in views}  # with the winner depth, as a run

    def band_of(cfg, v):  # the boundary band the query run gives this view (query.boundary_band, -1: auto)
        return auto_band(v.camera.width, v.camera.height) if cfg.boundary_band < 0 else cfg.boundary_band

    def run(deg: Degradation, **over):
        seg.degradation = deg
        cfg = dataclasses.replace(QueryConfig(), **over)
        out = {}
        t = time.perf_counter()
        for q in queries:
            cands = [ViewCandidates.of_view(v, r.mask, totals[v.index], band=band_of(cfg, v))
                     for v, r in zip(views, seg.segment(sviews, q))]
            out[q] = reduce_query(source.positions, q, cands, cfg)
        return out, (time.perf_counter() - t) / len(queries)

    def ious(sets: dict[str, np.ndarray]) -> dict[str, float]:
        pairs = [(gts[q], sets[q]) for q in queries]
        px = iou_2d(source, held, pairs)
        return {q: c.iou for q, c in zip(queries, px)}

    def mean(d):
        v = [x for x in d.values() if not np.isnan(x)]
        return float(np.mean(v)) if v else float("nan")

    # per-stage table, clean and degraded
    print("### Gain of each stage (mean 2D IoU over the queries with a held-out view)\n")
    print("| masks | raw lifting | + purity | + fusion | + clustering | + consistency | + completion (final) | s/query |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    per_query = {}
    finals = {}
    for name, deg in (("clean", Degradation()), ("dilate 4, drop 0.2, blobs 2", DEGRADED)):
        res, spq = run(deg)
        cells = []
        for st in ("lift", "purity", "fusion", "cluster", "consistency", "completion"):
            m = ious({q: res[q].stage_ids.get(st, np.empty(0, np.int64)) for q in queries})
            cells.append(mean(m))
            if st == "completion":
                per_query[name] = m
                finals[name] = res
        print(f"| {name} | " + " | ".join(f"{c:.3f}" for c in cells) + f" | {spq:.2f} |")
    print("\n### Per query (final 2D IoU)\n")
    print("| query | matched instances | GT Gaussians | clean | degraded |")
    print("|---|---:|---:|---:|---:|")
    for q in queries:
        a, b = per_query["clean"][q], per_query["dilate 4, drop 0.2, blobs 2"][q]
        print(f"| {q} | {seen[q]} | {len(gts[q]):,} | {a:.3f} | {b:.3f} |")

    if args.stages_only:
        return
    print("\n### Clustering ablation (degraded masks: dilate 4, drop 0.2, blobs 2; completion on)\n")
    print("| clustering | mean 2D IoU | mean 3D IoU | mean retrieved Gaussians |")
    print("|---|---:|---:|---:|")
    for name, over in (("multi-stage, phase 1 by view quorum (default)", {}),
                       ("multi-stage, phase 1 largest (paper)", {"phase1_select": "size"}),
                       ("single HDBSCAN", {"cluster": "hdbscan"}),
                       ("none", {"cluster": "none"}),
                       ("multi-stage, no completion", {"completion": False}),
                       ("multi-stage, no purity filter", {"purity": 0.0})):
        res, _ = run(DEGRADED, **over)
        sets = {q: (res[q].instances[0].ids if res[q].instances else np.empty(0, np.int64)) for q in queries}
        i3 = np.mean([len(np.intersect1d(gts[q], sets[q])) / max(len(np.union1d(gts[q], sets[q])), 1) for q in queries])
        print(f"| {name} | {mean(ious(sets)):.3f} | {i3:.3f} | {np.mean([len(s) for s in sets.values()]):,.0f} |")

    print("\n### Robustness study (mask degradations; retention relative to clean masks)\n")
    print("| degradation | mean 2D IoU | IoU retention | mean retrieved Gaussians | point retention |")
    print("|---|---:|---:|---:|---:|")
    base_iou, base_pts = None, None
    for name, deg in (("clean", Degradation()), ("dilate 2", Degradation(dilate=2)), ("dilate 4", Degradation(dilate=4)),
                      ("dilate 8", Degradation(dilate=8)), ("erode 2", Degradation(erode=2)), ("erode 4", Degradation(erode=4)),
                      ("drop 0.2", Degradation(drop=0.2)), ("drop 0.4", Degradation(drop=0.4)),
                      ("blobs 1", Degradation(blobs=1)), ("blobs 2", Degradation(blobs=2)), ("blobs 4", Degradation(blobs=4))):
        res, _ = run(deg)
        sets = {q: (res[q].instances[0].ids if res[q].instances else np.empty(0, np.int64)) for q in queries}
        m, pts = mean(ious(sets)), float(np.mean([len(s) for s in sets.values()]))
        base_iou, base_pts = (m, pts) if base_iou is None else (base_iou, base_pts)
        print(f"| {name} | {m:.3f} | {m / base_iou:.3f} | {pts:,.0f} | {pts / base_pts:.3f} |")
    print(f"\nPeak RSS of the benchmark process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


def _timed(cmd: list[str]) -> float:
    """Wall seconds of ``cmd``; its --out folder is removed first, so no run cache makes it warm."""
    import shutil

    shutil.rmtree(cmd[cmd.index("--out") + 1], ignore_errors=True)
    t = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def speed(args) -> None:
    data = Path(args.data or ROOT / "bench" / "out" / f"{args.kind}-speed-{int(args.gaussians)}")
    ensure_scene(args.kind, int(args.gaussians), data, width=512, height=512, n_cameras=28)
    cams = read_cameras_json(data / "cameras.json")
    q_idx = query_view_indices(len(cams), limit=24)
    if len(q_idx) < 24:
        raise SystemExit(f"only {len(q_idx)} query views")
    _, inst = read_instances(data / "instances.json")
    queries = [i.text for i in inst][:20]
    qfile = data / "queries20.txt"
    qfile.write_text("\n".join(queries) + "\n")
    qg = [str(ROOT / ".venv" / "bin" / "qg")] if (ROOT / ".venv" / "bin" / "qg").exists() else [sys.executable, "-m", "qg_dist.cli.main"]
    common = ["--views", "24", "--out"]
    # the package's bytecode, as any install has it (this machine sets PYTHONDONTWRITEBYTECODE)
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "qg_dist")], check=True, stdout=subprocess.DEVNULL)
    _timed(qg + ["query", str(data / "scene.ply"), queries[0]] + common + [str(data / "warmup")])  # numba cache
    colds = [_timed(qg + ["query", str(data / "scene.ply"), q] + common + [str(data / f"cold{k}")]) for k, q in enumerate(queries[:5])]
    batch = _timed(qg + ["batch", str(data / "scene.ply"), "--queries", str(qfile)] + common + [str(data / "batch")])
    run = json.loads((data / "batch" / "run.json").read_text())
    w, h = cams[q_idx[0]].width, cams[q_idx[0]].height
    print(f"## Speed: {args.kind}, {run['n_gaussians']:,} Gaussians, {len(run['query_views'])} views at {w}x{h}\n")
    print(f"Machine: {machine()}, {time.strftime('%Y-%m-%d')}. Command: `python bench/query.py speed --kind {args.kind} --gaussians {args.gaussians:g}`. "
          "Each figure is the wall time of a fresh `qg` process (imports, numba cache load, scene load, render, "
          "segment, lift, fuse, cluster, complete, write outputs).\n")
    print("| run | seconds |")
    print("|---|---:|")
    print(f"| cold `qg query` (median of 5 queries; min-max {min(colds):.2f}-{max(colds):.2f}) | {np.median(colds):.2f} |")
    print(f"| `qg batch` of {len(queries)} queries | {batch:.2f} |")
    print(f"| batch / cold query | {batch / np.median(colds):.2f}x |")
    print(f"| batch render of the {len(run['query_views'])} views (once) | {run['render_seconds']:.2f} |")
    import pyarrow.parquet as pq

    t = pq.read_table(data / "batch" / "instances.parquet").to_pylist()
    per = {s: sum(r[f"time_{s}_s"] for r in t) for s in ("segment", "lift", "fusion", "cluster", "consistency", "completion")}
    print("| batch stage sums (s) | " + ", ".join(f"{k} {v:.2f}" for k, v in per.items()) + " |")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("quality")
    a.add_argument("--gaussians", type=float, default=1e6)
    a.add_argument("--queries", type=int, default=16)
    a.add_argument("--data", default=str(ROOT / "bench" / "out" / "city6"))
    a.add_argument("--stages-only", action="store_true",
                   help="only the per-stage and per-query tables (no clustering ablation, no robustness study)")
    a.set_defaults(fn=quality)
    b = sub.add_parser("speed")
    b.add_argument("--kind", choices=["indoor", "city", "street"], default="indoor")
    b.add_argument("--gaussians", type=float, default=1e5)
    b.add_argument("--data", default=None, help="scene folder (default bench/out/<kind>-speed-<N>)")
    b.set_defaults(fn=speed)
    args = p.parse_args()
    args.fn(args)


if __name__ == "__main__":
    main()
