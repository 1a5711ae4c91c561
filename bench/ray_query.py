"""Queries through Ray on a tile store: a batch of many queries vs separate cold queries, and a 10^7 city
query cold and warm, with each actor's peak RSS beside the memory it declared.

    python bench/ray_query.py batch --gaussians 1e6 --queries 100 --views 16 --image-scale 0.5
    python bench/ray_query.py city --gaussians 1e7 --views 16 --image-scale 0.5
    python bench/ray_query.py scale --sizes 1e5,1e6,1e7,1e8

Set-up (kept in --data for reruns): ``qg synth city --gaussians N --seed 0`` and ``qg tile --max-per-tile
250000 --labels``; a Ray head on this machine (``ray start --head --num-cpus 2``) that every ``qg`` child
joins with ``--executor ray --address HOST:PORT``, stopped at the end. Every figure is the wall time of a
fresh ``qg`` process (imports, Ray connect, actors, render, segment, lift, reducer tasks, outputs); its
peak RSS comes from wait4, the actors' and reducers' from their own ru_maxrss (run.json).

batch: the queries are every instance text of the city, every category, and texts that match nothing
(users ask for absent things too), up to --queries; one ``qg batch`` of all of them, then
--cold-sample separate ``qg query`` runs (each its own --out, so nothing is cached), whose median times
the number of queries is what separate cold queries would cost.

city: (1) cold ``qg query`` of one text; (2) warm, the same query again with the same --cache: the
per-view candidates are loaded, only the reducer runs; (3) warm, a new query with the views cached and
masks from an external segmenter (``--segmenter masks``; the masks are made beforehand from the labels,
as a perfect segmenter would, and their cost is not counted); (4) warm, a new query with the views
cached and the annotations segmenter, whose label render goes through every tile again.
Adds its section at the top of bench/results/ray_<mode>.md (earlier sections kept) unless --no-write.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
QG = [sys.executable, "-m", "qg_dist.cli.main"]
ABSENT = ["purple elephant", "golden helicopter", "pink submarine", "wooden windmill", "red telephone box",
          "yellow taxi boat", "glass pyramid", "stone lighthouse", "blue ferris wheel", "green tractor",
          "silver rocket", "orange tent", "white yacht", "black piano", "brick chimney", "red barn",
          "steel crane", "marble obelisk", "neon sign", "wooden bridge", "copper dome", "paper lantern",
          "rubber duck", "ice sculpture", "hot air balloon", "bamboo hut", "railway signal", "water tower",
          "post box", "sundial", "bus shelter", "bicycle rack", "scooter", "playground slide"]


def machine() -> str:
    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def run_child(argv: list[str], log: Path) -> tuple[float, float]:
    """(wall s, peak RSS MiB) of a child process; its output goes to ``log``."""
    t = time.perf_counter()
    with open(log, "w") as f:
        p = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT)
        _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"failed: {' '.join(argv)} (see {log})")
    return wall, ru.ru_maxrss / 1024.0


def ensure_store(n: int, data: Path) -> tuple[Path, Path]:
    d, store = data / f"city_{n}", data / f"city_{n}.zarr"
    if not (d / "scene.ply").exists():
        subprocess.run(QG + ["synth", "city", "--gaussians", str(n), "--seed", "0", "--out", str(d)], check=True)
    if not (store / "zarr.json").exists():
        subprocess.run(QG + ["tile", str(d / "scene.ply"), "--out", str(store), "--max-per-tile", "250000",
                             "--labels", str(d / "labels.npy")], check=True)
    return d, store


class RayHead:
    def __init__(self, tmp: Path):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        self.port = s.getsockname()[1]
        s.close()
        self.env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "RAY_AUTH_MODE")}
        self.tmp = tmp

    def __enter__(self):
        subprocess.run([str(BIN / "ray"), "start", "--head", "--num-cpus", "2", "--port", str(self.port),
                        "--include-dashboard", "false", "--disable-usage-stats", "--node-ip-address", "127.0.0.1"],
                       check=True, env=self.env, capture_output=True)
        self.address = f"127.0.0.1:{self.port}"
        return self

    def __exit__(self, *exc):
        subprocess.run([str(BIN / "ray"), "stop", "--force"], env=self.env, capture_output=True)


def run_info(out: Path) -> dict:
    return json.loads((out / "run.json").read_text())


def actor_line(info: dict) -> str:
    ray = info.get("executor", {})
    actors = ray.get("actors", [])
    if not actors:
        return "no actors started (everything cached)"
    peak = max(a["peak_private_mib"] for a in actors)
    rss = max(a["peak_rss_mib"] for a in actors)
    return (f"{len(actors)} tile actor(s): peak private RSS {peak:.0f} MiB vs {ray['actor_memory_declared_mib']:.0f} "
            f"MiB declared (ru_maxrss {rss:.0f} MiB, which also counts object-store pages the actor touched); "
            f"reducer tasks: peak private RSS {ray.get('reducer_peak_private_mib', float('nan')):.0f} MiB vs "
            f"{ray.get('reducer_memory_declared_mib', float('nan')):.0f} MiB declared")


def common_args(d: Path, args) -> list[str]:
    return ["--cameras", str(d / "cameras.json"), "--instances", str(d / "instances.json"),
            "--views", str(args.views), "--image-scale", str(args.image_scale), "--executor", "ray",
            "--view-batch", str(args.view_batch)]


def batch(args) -> list[str]:
    n = int(args.gaussians)
    data = Path(args.data)
    d, store = ensure_store(n, data)
    inst = json.loads((d / "instances.json").read_text())["instances"]
    texts = list(dict.fromkeys([i["text"] for i in inst] + sorted({i["category"] for i in inst}) + ABSENT))
    queries = texts[:args.queries]
    qfile = data / f"queries_{len(queries)}.txt"
    qfile.write_text("\n".join(queries) + "\n")
    n_absent = sum(q in ABSENT for q in queries)
    work = data / f"raybench_batch_{n}"
    subprocess.run(["rm", "-rf", str(work)], check=True)
    work.mkdir(parents=True)
    with RayHead(work) as head:
        com = common_args(d, args) + ["--address", head.address]
        # numba caches and Ray worker start once, outside the timings
        run_child(QG + ["query", str(store), queries[0], *com, "--views", "2", "--out", str(work / "warmup")],
                  work / "warmup.log")
        wall_b, rss_b = run_child(QG + ["batch", str(store), "--queries", str(qfile), *com, "--out",
                                        str(work / "batch")], work / "batch.log")
        info_b = run_info(work / "batch")
        sample = [queries[int(k)] for k in np.linspace(0, len(queries) - 1, args.cold_sample).round()]
        colds = []
        for k, q in enumerate(sample):
            colds.append(run_child(QG + ["query", str(store), q, *com, "--out", str(work / f"cold{k}")],
                                   work / f"cold{k}.log"))
    found = sum(1 for line in (work / "batch.log").read_text().splitlines() if " #0: " in line)
    cold = float(np.median([c[0] for c in colds]))
    return [
        f"## Batch of {len(queries)} queries through Ray: city of {n:,} Gaussians\n",
        f"Machine: {machine()}; {datetime.date.today()}. Command: `python bench/ray_query.py batch --gaussians "
        f"{args.gaussians:g} --queries {args.queries} --views {args.views} --image-scale {args.image_scale} "
        f"--view-batch {args.view_batch}`. "
        f"A Ray head (2 CPUs) on this machine; {args.views} query views at {args.image_scale}x the cameras' "
        f"resolution; queries: {len(queries) - n_absent} instance texts and categories, {n_absent} texts that "
        "match nothing; annotations segmenter.\n",
        "| run | seconds | peak RSS MiB (driver) |",
        "|---|---:|---:|",
        f"| `qg batch` of {len(queries)} queries | {wall_b:.1f} | {rss_b:.0f} |",
        f"| per query, amortised | {wall_b / len(queries):.2f} | |",
        f"| one cold `qg query` (median of {len(colds)}: {', '.join(f'{c[0]:.1f}' for c in colds)}) | {cold:.1f} | "
        f"{max(c[1] for c in colds):.0f} |",
        f"| {len(queries)} separate cold queries (median x {len(queries)}) | {cold * len(queries):.0f} | |",
        f"| batch / separate | {wall_b / (cold * len(queries)):.3f} | |",
        "",
        f"Batch: {found} queries found an instance; render of the views {info_b['render_seconds']:.1f} s; "
        f"{actor_line(info_b)}.",
    ]


def write_masks(store_path: Path, d: Path, text: str, cams_scaled: list, out: Path) -> None:
    """PNG masks of ``text`` per query view, from the labels in the store (a perfect segmenter)."""
    from qg_dist.scene.labels import read_instances
    from qg_dist.segment.annotations import AnnotationSegmenter, source_masks
    from qg_dist.segment.base import SegView
    from qg_dist.sources import StoreSource
    from qg_dist.util.images import save_png

    _, inst = read_instances(d / "instances.json")
    seg = AnnotationSegmenter(inst, render_masks=source_masks(StoreSource.open(str(store_path)).labelled(None)))
    out.mkdir(parents=True, exist_ok=True)
    for r, (i, cam) in zip(seg.segment([SegView(c.name, None, c, i) for i, c in cams_scaled], text), cams_scaled):
        save_png(out / f"{cam.name}.png", (r.mask * 255).astype(np.uint8))


def visible_texts(d: Path, inst: list[dict], cams: list, k: int) -> list[str | None]:
    """``k`` instance texts (buses, fountains, statues, kiosks) whose centroid projects into >= 4 of the
    query views (in front of the camera, inside the image; occlusion ignored), most-seen first."""
    from qg_dist.scene.io import load_scene

    labels = np.load(d / "labels.npy")
    pos = load_scene(d / "scene.ply").positions
    cand = [i for i in inst if i["category"] in ("bus", "fountain", "statue", "kiosk")]
    seen = []
    for i in cand:
        c = pos[labels == i["id"]].mean(axis=0)
        n = 0
        for cam in cams:
            x = np.asarray(cam.R) @ c + np.asarray(cam.t)
            if x[2] > 0.2:
                u, v = cam.fx * x[0] / x[2] + cam.ppx, cam.fy * x[1] / x[2] + cam.ppy
                n += 0 <= u < cam.width and 0 <= v < cam.height
        seen.append((n, i["text"]))
    seen.sort(key=lambda t: -t[0])
    out = [t for n, t in seen if n >= 4][:k]
    return out + [None] * (k - len(out))


def city(args) -> list[str]:
    from qg_dist.cameras.inria_json import read_cameras_json
    from qg_dist.query.views import query_view_indices

    n = int(args.gaussians)
    data = Path(args.data)
    d, store = ensure_store(n, data)
    inst = json.loads((d / "instances.json").read_text())["instances"]
    work = data / f"raybench_city_{n}"
    subprocess.run(["rm", "-rf", str(work)], check=True)
    work.mkdir(parents=True)
    cams = read_cameras_json(d / "cameras.json")
    idx = query_view_indices(len(cams), limit=args.views)
    scaled = [(i, cams[i].scaled(args.image_scale)) for i in idx]
    # queries whose object the query views see: the category with the most instances, then two instance
    # texts found in the views by a perfect segmenter (so warm queries ask for something that is there)
    first = args.text or "building"
    cache = work / "cache"
    rows = []
    with RayHead(work) as head:
        com = common_args(d, args) + ["--address", head.address, "--cache", str(cache)]
        run_child(QG + ["query", str(store), first, *common_args(d, args), "--address", head.address, "--views", "1",
                        "--out", str(work / "warmup"), "--no-cache"], work / "warmup.log")  # numba caches
        wall, rss = run_child(QG + ["query", str(store), first, *com, "--out", str(work / "cold")], work / "cold.log")
        info = run_info(work / "cold")
        rows.append(("cold: render, segment, reduce", first, wall, rss, info))
        wall, rss = run_child(QG + ["query", str(store), first, *com, "--out", str(work / "warm_same")],
                              work / "warm_same.log")
        rows.append(("warm: same query (candidates cached)", first, wall, rss, run_info(work / "warm_same")))
        second, third = visible_texts(d, inst, [c for _, c in scaled], 2)
        if second:
            masks = work / "masks"
            write_masks(store, d, second, scaled, masks)
            wall, rss = run_child(QG + ["query", str(store), second, *com, "--segmenter", "masks", "--masks",
                                        str(masks), "--out", str(work / "warm_masks")], work / "warm_masks.log")
            rows.append(("warm: new query, views cached, external masks", second, wall, rss,
                         run_info(work / "warm_masks")))
        if third:
            wall, rss = run_child(QG + ["query", str(store), third, *com, "--out", str(work / "warm_ann")],
                                  work / "warm_ann.log")
            rows.append(("warm: new query, views cached, annotations (label render)", third, wall, rss,
                         run_info(work / "warm_ann")))
    w, h = scaled[0][1].width, scaled[0][1].height
    out = [
        f"## One query through Ray on a {n:,}-Gaussian city store\n",
        f"Machine: {machine()}; {datetime.date.today()}. Command: `python bench/ray_query.py city --gaussians "
        f"{args.gaussians:g} --views {args.views} --image-scale {args.image_scale} --view-batch {args.view_batch}`. "
        f"A Ray head (2 CPUs) on "
        f"this machine; store of {json.loads((store / 'zarr.json').read_text())['attributes']['qg_tile_store']['n_tiles']} "
        f"tiles (K = 250,000); {len(idx)} query views at {w}x{h}.\n",
        "| run | query | seconds | driver peak RSS MiB | render s | views rendered / loaded | candidates computed / loaded |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for name, q, wall, rss, info in rows:
        rc = info.get("run_cache", {})
        out.append(f"| {name} | {q[:40]} | {wall:.1f} | {rss:.0f} | {info['render_seconds']:.1f} | "
                   f"{rc.get('views_rendered', 0)} / {rc.get('views_loaded', 0)} | "
                   f"{rc.get('candidates_computed', 0)} / {rc.get('candidates_loaded', 0)} |")
    out += ["", f"Cold run: {actor_line(rows[0][4])}."]
    return out


def scale(args) -> list[str]:
    """One cold query per scene size (each a fresh ``qg query`` with nothing cached), through Ray."""
    data = Path(args.data)
    sizes = [int(float(x)) for x in args.sizes.split(",")]
    text = args.text or "building"
    rows = []
    for n in sizes:
        t0 = time.perf_counter()
        d, store = ensure_store(n, data)
        prep = time.perf_counter() - t0
        work = data / f"raybench_scale_{n}"
        subprocess.run(["rm", "-rf", str(work)], check=True)
        work.mkdir(parents=True)
        with RayHead(work) as head:
            com = common_args(d, args) + ["--address", head.address, "--no-cache"]
            run_child(QG + ["query", str(store), text, *com, "--views", "1", "--out", str(work / "warmup")],
                      work / "warmup.log")  # numba caches, the Ray worker's first start
            load = os.getloadavg()[0]
            wall, rss = run_child(QG + ["query", str(store), text, *com, "--out", str(work / "cold")],
                                  work / "cold.log")
        info = run_info(work / "cold")
        ex = info.get("executor", {})
        actors = ex.get("actors", [])
        n_tiles = json.loads((store / "zarr.json").read_text())["attributes"]["qg_tile_store"]["n_tiles"]
        found = [line for line in (work / "cold.log").read_text().splitlines() if " #0: " in line]
        rows.append((n, n_tiles, wall, rss, info["render_seconds"], max((a["peak_private_mib"] for a in actors),
                     default=float("nan")), ex.get("actor_memory_declared_mib", float("nan")),
                     sum(a["loads"] for a in actors), load, prep, bool(found)))
        print(rows[-1], flush=True)
    out = [
        "## Cold query through Ray against the scene size\n",
        f"Machine: {machine()}; {datetime.date.today()}. Command: `python bench/ray_query.py scale --sizes "
        f"{args.sizes} --views {args.views} --image-scale {args.image_scale}`. Scenes `qg synth city --gaussians N "
        f"--seed 0`, stores `qg tile --max-per-tile 250000 --labels` (not timed); a Ray head (2 CPUs) on this "
        f"machine per size; one cold `qg query STORE \"{text}\"` (annotations, {args.views} views at "
        f"{args.image_scale}x the cameras' resolution, --no-cache), after a one-view warm-up query.\n",
        "| N | tiles | cold query s | driver peak RSS MiB | render s | actor peak private MiB | actor declared MiB "
        "| tile loads | load avg at start | found |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for n, t, wall, rss, rs, ap, ad, loads, la, _, ok in rows:
        out.append(f"| {n:,} | {t} | {wall:.1f} | {rss:.0f} | {rs:.1f} | {ap:.0f} | {ad:.0f} | {loads} | {la:.1f} | "
                   f"{'yes' if ok else 'no'} |")
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="mode", required=True)
    for name, fn, n in (("batch", batch, 1e6), ("city", city, 1e7)):
        a = sub.add_parser(name)
        a.add_argument("--gaussians", type=float, default=n)
        a.add_argument("--views", type=int, default=16)
        a.add_argument("--image-scale", type=float, default=0.5)
        a.add_argument("--view-batch", type=int, default=16, help="views per tile load (qg --view-batch)")
        a.add_argument("--data", default="/tmp/qb")
        a.add_argument("--no-write", action="store_true")
        if name == "batch":
            a.add_argument("--queries", type=int, default=100)
            a.add_argument("--cold-sample", type=int, default=3)
        else:
            a.add_argument("--text", help="the cold query (default: building)")
        a.set_defaults(fn=fn)
    a = sub.add_parser("scale")
    a.add_argument("--sizes", default="1e5,1e6,1e7,1e8")
    a.add_argument("--views", type=int, default=16)
    a.add_argument("--image-scale", type=float, default=0.5)
    a.add_argument("--view-batch", type=int, default=16)
    a.add_argument("--data", default="/tmp/qb")
    a.add_argument("--text", help="the query (default: building)")
    a.add_argument("--no-write", action="store_true")
    a.set_defaults(fn=scale)
    args = p.parse_args()
    lines = args.fn(args)
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.no_write:  # the new section goes above the earlier ones, which stay
        path = ROOT / "bench" / "results" / f"ray_{args.mode}.md"
        earlier = path.read_text() if path.exists() else ""
        tmp = path.with_suffix(".md.tmp")
        tmp.write_text(text + ("\n" + earlier if earlier else ""))
        tmp.replace(path)


if __name__ == "__main__":
    main()
