"""Tile work over a simulated multi-node Ray cluster (ray.cluster_utils.Cluster) vs the local tiled render.

    python bench/dist.py                          # 200k-Gaussian city, K = 10,000, 3 nodes x 1 CPU, 8 views
    python bench/dist.py --gaussians 60000 --max-per-tile 4000 --nodes 2 --views 4 --no-write

Steps: (1) ``qg synth city`` into ``--data`` and ``import_scene`` into a tile store (kept for reruns);
(2) the local sequential reference ``render_store`` per view (timed); (3) a Cluster of ``--nodes`` raylets
on this machine (each ``--cpus-per-node`` CPUs), a RayExecutor with 0.5-CPU tile actors spread over them,
the same views rendered (cold: actors start and load tiles; then warm: the same executor again); (4) per
node: actors, tiles owned, tile loads and (view, tile) renders; ids identical to the reference, RGB max
difference. Writes bench/results/dist.md unless --no-write. All nodes share this machine's cores, so the
times measure overhead, not speed-up.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gaussians", type=int, default=200_000)
    ap.add_argument("--max-per-tile", type=int, default=10_000)
    ap.add_argument("--nodes", type=int, default=3)
    ap.add_argument("--cpus-per-node", type=float, default=1.0)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--data", default=str(ROOT / "out/bench-dist"))
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()

    import ray
    from ray.cluster_utils import Cluster

    from qg_dist.cameras.inria_json import read_cameras_json
    from qg_dist.config import Config, apply_overrides
    from qg_dist.distributed.executor import RayExecutor
    from qg_dist.sources import StoreSource
    from qg_dist.query.views import query_view_indices
    from qg_dist.render.types import RenderResult
    from qg_dist.store.reader import open_store
    from qg_dist.store.writer import import_scene
    from qg_dist.synth.build import synth_scene
    from qg_dist.sortlast.render import render_store

    data = Path(args.data) / f"city-{args.gaussians}"
    if not (data / "scene.ply").exists():
        synth_scene("city", args.gaussians, 1, data, width=192, height=108, n_cameras=32)
    store_path = data / f"store-{args.max_per_tile}.zarr"
    if not store_path.exists():
        import_scene(data / "scene.ply", store_path, max_per_tile=args.max_per_tile)
    store = open_store(store_path)
    cams = read_cameras_json(data / "cameras.json")
    idx = query_view_indices(len(cams), limit=args.views)

    t0 = time.perf_counter()
    ref = [RenderResult.from_partial(render_store(store, cams[i])) for i in idx]
    t_local = time.perf_counter() - t0

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": args.cpus_per_node})
    for _ in range(args.nodes - 1):
        cluster.add_node(num_cpus=args.cpus_per_node)
    cluster.wait_for_nodes()
    ray.init(address=cluster.address, log_to_driver=False)
    try:
        cfg = apply_overrides(Config(), {"ray": {"num_cpus": 0.5, "compositor_cpus": 0.5},
                                         "run": {"view_batch": args.views}}, "bench")
        t0 = time.perf_counter()
        ex = RayExecutor(StoreSource.open(str(store_path)), cfg)
        views = ex.render_views(cams, idx)
        t_cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        views = ex.render_views(cams, idx)
        t_warm = time.perf_counter() - t0
        info = ex.actor_info()
        ex.close()
    finally:
        ray.shutdown()
        cluster.shutdown()

    same_ids = all(np.array_equal(v.max_id, r.max_id) for v, r in zip(views, ref))
    rgb_diff = max(float(np.abs(v.rgb - r.rgb).max()) for v, r in zip(views, ref))
    per_node = defaultdict(lambda: {"actors": 0, "tiles": 0, "loads": 0, "renders": 0})
    for i in info:
        n = per_node[i["node"][:8]]
        n["actors"] += 1
        n["tiles"] += len(i["tiles"])
        n["loads"] += i["loads"]
        n["renders"] += i["renders"]
    cmd = "python bench/dist.py " + " ".join(sys.argv[1:])
    lines = [
        "# Distributed render on Ray: benchmarks", "",
        f"## {args.gaussians:,}-Gaussian synthetic city, K = {args.max_per_tile:,} ({store.n_tiles} tiles), "
        f"{len(idx)} views of 192x108, {args.nodes} simulated nodes x {args.cpus_per_node:g} CPU", "",
        f"Command: `{cmd.strip()}`  ",
        f"Machine: {platform.machine()}, {platform.processor() or 'cpu'}, {__import__('os').cpu_count()} cores "
        f"(all nodes share them), Ray {ray.__version__}, {datetime.date.today()}", "",
        "| path | seconds | per view |", "|---|---|---|",
        f"| local `render_store` (sequential) | {t_local:.2f} | {t_local / len(idx):.3f} |",
        f"| Ray, cold (actors start, tiles loaded) | {t_cold:.2f} | {t_cold / len(idx):.3f} |",
        f"| Ray, warm (same actors, tiles cached up to cache_tiles) | {t_warm:.2f} | {t_warm / len(idx):.3f} |",
        "", f"Ids identical to the local reference: {same_ids}; RGB max abs difference {rgb_diff:.2e}.", "",
        "Per node (two render batches; loads <= tiles x batches: one load serves every view of a batch):", "",
        "| node | actors | tiles owned | tile loads | (view, tile) renders |", "|---|---|---|---|---|",
    ]
    for node, n in sorted(per_node.items()):
        lines.append(f"| {node} | {n['actors']} | {n['tiles']} | {n['loads']} | {n['renders']} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.no_write:
        (ROOT / "bench/results/dist.md").write_text(text)
    return 0 if same_ids else 1


if __name__ == "__main__":
    sys.exit(main())
