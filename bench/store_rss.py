"""Peak RSS of `qg render STORE` vs `qg render SCENE` for one aerial view that sees the whole city, as the
scene grows (same K), plus per-view render time through tiles vs monolithic and the frustum culling rate.

    python bench/store_rss.py                                   # 10^6 and 10^7 Gaussians, K = 250,000
    python bench/store_rss.py --sizes 1e6 --max-per-tile 65536 --width 480 --height 270

Steps per size N: (1) `qg synth city --gaussians N` and `qg tile --max-per-tile K` into --data (kept for
reruns); (2) one nadir camera over the centre of the store's bounds, high enough to see every tile's
centres; (3) `qg render STORE` and `qg render SCENE` (npz) each in a child process: peak RSS from
wait4's ru_maxrss and wall time; (4) a timing child per path: the render of the view alone
(render_store from the store with no tile cache / render of the loaded scene) and the culling stats.
Writes bench/results/store.md unless --no-write.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
QG = [PY, "-m", "qg_dist.cli.main"]


def run_child(argv: list[str]) -> tuple[float, float, str]:
    """(peak RSS MiB, wall s, stdout) of a child process."""
    t = time.perf_counter()
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=ROOT, text=True)
    out = p.stdout.read()
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"failed ({status}): {' '.join(argv)}")
    return ru.ru_maxrss / 1024.0, wall, out


def nadir_camera(store_path: Path, out: Path, width: int, height: int, fov_deg: float = 60.0) -> None:
    """cameras.json with one straight-down view (z up) that sees the centres of every tile."""
    from qg_dist.store import open_store

    ix = open_store(store_path).index
    lo, hi = ix.centre_lo.min(axis=0), ix.centre_hi.max(axis=0)
    tx = np.tan(np.radians(fov_deg) / 2)
    fx = width / 2 / tx
    ty = height / 2 / fx
    h = 1.05 * max((hi[0] - lo[0]) / 2 / tx, (hi[1] - lo[1]) / 2 / ty)
    c = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] + h]
    cam = {"id": 0, "img_name": "aerial_all", "width": width, "height": height, "position": [float(v) for v in c],
           "rotation": [[1, 0, 0], [0, -1, 0], [0, 0, -1]], "fx": fx, "fy": fx}
    out.write_text(json.dumps([cam]))


def child_time(args) -> int:
    """Time each view of --cameras alone in this process (after a tiny warm-up render, so numba's JIT is
    not counted): store (tiles read from the store for each view, no cache) or monolithic."""
    from qg_dist.cameras.inria_json import read_cameras_json

    cams = read_cameras_json(args.cameras)
    out = []
    if args.mode == "store":
        from qg_dist.store import open_store
        from qg_dist.tiles.tile_render import render_store

        store = open_store(args.path)
        render_store(store, cams[0].scaled(0.03))
        for cam in cams:
            stats: dict = {}
            t = time.perf_counter()
            render_store(store, cam, stats=stats)
            out.append({"view": cam.name, "render_s": time.perf_counter() - t, **stats})
    else:
        from qg_dist.render.api import render
        from qg_dist.scene.io import load_scene

        t = time.perf_counter()
        scene = load_scene(args.path)
        load_s = time.perf_counter() - t
        render(scene, cams[0].scaled(0.03))
        for cam in cams:
            t = time.perf_counter()
            render(scene, cam)
            out.append({"view": cam.name, "render_s": time.perf_counter() - t, "load_s": load_s})
    print(json.dumps(out))
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="1e6,1e7")
    ap.add_argument("--max-per-tile", type=int, default=250_000)
    ap.add_argument("--data", default="/tmp/qg_store_bench")
    ap.add_argument("--width", type=int, default=960)
    ap.add_argument("--height", type=int, default=540)
    ap.add_argument("--query", default="building", help="the text `qg query` asks for on the whole-city view")
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--child", choices=["store", "mono"], help=argparse.SUPPRESS)
    ap.add_argument("--path", help=argparse.SUPPRESS)
    ap.add_argument("--cameras", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        args.mode = args.child
        return child_time(args)

    data = Path(args.data)
    data.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in [int(float(s)) for s in args.sizes.split(",")]:
        d = data / f"city_{n}"
        store = data / f"city_{n}_K{args.max_per_tile}.zarr"
        if not (d / "scene.ply").exists():
            subprocess.run(QG + ["synth", "city", "--gaussians", str(n), "--out", str(d), "-q"], cwd=ROOT, check=True)
        if not store.exists():
            subprocess.run(QG + ["tile", str(d / "scene.ply"), "--out", str(store), "--max-per-tile",
                                 str(args.max_per_tile), "--labels", str(d / "labels.npy")], cwd=ROOT, check=True,
                           stderr=subprocess.DEVNULL)
        cams = data / f"aerial_{n}.json"
        nadir_camera(store, cams, args.width, args.height)
        timing = data / f"timing_{n}.json"  # + the synth city's first oblique aerial view, at the same size
        oblique = next(c for c in json.loads((d / "cameras.json").read_text()) if "aerial" in c["img_name"])
        k = args.width / oblique["width"]
        oblique.update(width=args.width, height=round(oblique["height"] * k), fx=oblique["fx"] * k, fy=oblique["fy"] * k)
        timing.write_text(json.dumps(json.loads(cams.read_text()) + [oblique]))
        r = {"n": n}
        from qg_dist.store import open_store

        r["tiles"] = open_store(store).n_tiles
        for key, path in (("store", store), ("mono", d / "scene.ply")):
            rss, wall, out = run_child(QG + ["render", str(path), "--cameras", str(cams), "--format", "npz",
                                             "--out", str(data / f"out_{key}_{n}")])
            r[f"{key}_rss"], r[f"{key}_wall"] = rss, wall
            r[f"{key}_msg"] = out.strip().splitlines()[-1]
            _, _, tout = run_child([PY, str(Path(__file__).resolve()), "--child", key, "--path", str(path),
                                    "--cameras", str(timing)])
            r[f"{key}_time"] = json.loads(tout.strip().splitlines()[-1])
        # qg query on the same whole-city view (camera 0 is held out, so a copy of it goes first)
        qcams = data / f"query_{n}.json"
        one = json.loads(cams.read_text())
        qcams.write_text(json.dumps([dict(one[0], img_name="heldout", id=0)] + [dict(one[0], id=1)]))
        for key, path in (("store", store), ("mono", d / "scene.ply")):
            extra = ["--instances", str(d / "instances.json")] if key == "store" else []
            rss, wall, _ = run_child(QG + ["query", str(path), args.query, "--cameras", str(qcams), *extra,
                                           "--out", str(data / f"query_{key}_{n}")])
            r[f"{key}_qrss"], r[f"{key}_qwall"] = rss, wall
        a = np.load(data / f"out_mono_{n}" / "aerial_all.npz")
        b = np.load(data / f"out_store_{n}" / "aerial_all.npz")
        r["ids_equal"] = float((a["max_id"] == b["max_id"]).mean())
        r["covered"] = float((a["max_id"] >= 0).mean())
        print(json.dumps(r), flush=True)
        rows.append(r)

    lines = ["# `qg render STORE` memory and time vs `qg render SCENE`", "",
             f"Command: `python bench/store_rss.py --sizes {args.sizes} --max-per-tile {args.max_per_tile} "
             f"--width {args.width} --height {args.height}` ({datetime.date.today()}, {platform.processor() or platform.machine()}, "
             f"{os.cpu_count()} cores shared with other work; times indicative only).", "",
             "One nadir view over the whole city (every tile's centres inside the frustum), "
             f"{args.width}x{args.height}, `qg synth city` (SH degree 0), `qg tile --max-per-tile {args.max_per_tile:,}`. "
             "Peak RSS = ru_maxrss of the whole `qg render` child process (Python, imports, scene or tiles, "
             "frame, npz write). Per-view time = the render call alone, in a separate child: `render_store` "
             "reading every tile from the store (no cache) vs `render` of the scene already in memory (the "
             "scene's load time is listed apart).", "",
             "| N | tiles | STORE peak RSS MiB | SCENE peak RSS MiB | STORE wall s | SCENE wall s | max_id equal |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['n']:,} | {r['tiles']} | {r['store_rss']:.0f} | {r['mono_rss']:.0f} | {r['store_wall']:.1f} | "
                     f"{r['mono_wall']:.1f} | {r['ids_equal']:.4%} |")
    lines += ["", "Per-view render time (the call alone; JIT warmed up) and frustum culling (tiles skipped from the "
                  "index or by their splat footprint, never read / never drawn):", "",
              "| N | view | tiled s | mono s (scene load s) | tiled / mono | tiles rendered / culled | culling rate |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        for st, mo in zip(r["store_time"], r["mono_time"]):
            culled = st["skipped_by_index"] + st["skipped_by_splats"]
            lines.append(f"| {r['n']:,} | {st['view']} | {st['render_s']:.2f} | {mo['render_s']:.2f} ({mo['load_s']:.1f}) | "
                         f"{st['render_s'] / mo['render_s']:.1f}x | {st['rendered']} / {culled} | "
                         f"{culled / max(st['tiles'], 1):.1%} |")
    lines += ["", f"`qg query` of {args.query!r} on the same whole-city view (annotations segmenter; the label render "
                  "rides along with the image pass), peak RSS of the whole child process:", "",
              "| N | STORE query peak RSS MiB | SCENE query peak RSS MiB | STORE wall s | SCENE wall s |",
              "| --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['n']:,} | {r['store_qrss']:.0f} | {r['mono_qrss']:.0f} | {r['store_qwall']:.1f} | "
                     f"{r['mono_qwall']:.1f} |")
    if len(rows) >= 2:
        a, b = rows[0], rows[-1]
        lines += ["", f"RSS growth {a['n']:,} -> {b['n']:,}: `qg render` STORE x{b['store_rss'] / a['store_rss']:.2f} "
                      f"(target <= 1.5), SCENE x{b['mono_rss'] / a['mono_rss']:.2f}; `qg query` STORE "
                      f"x{b['store_qrss'] / a['store_qrss']:.2f} (target <= 1.5), SCENE x{b['mono_qrss'] / a['mono_qrss']:.2f}."]
    lines += ["", "A single view reads each tile once, so `qg render` keeps no tile cache for one view; with several "
                  "views it keeps up to `--tile-cache-mb` (default 256) of loaded tiles between views (LRU)."]
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.no_write:
        (ROOT / "bench" / "results" / "store.md").write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
