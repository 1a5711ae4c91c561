"""Memory and time of the tile store: `qg render STORE` vs `qg render SCENE` (default), `qg tile` itself
(``--bench import``), and tile loads per codec and chunk size (``--bench codecs``).

    python bench/store_rss.py                                   # 10^6 and 10^7 Gaussians, K = 250,000
    python bench/store_rss.py --sizes 1e6 --max-per-tile 65536 --width 480 --height 270
    python bench/store_rss.py --bench import --sizes 1e6,1e7,1e8 --old /work/baseline --old-sizes 1e6,1e7
    python bench/store_rss.py --bench codecs --stores A.zarr,B.zarr --chunks 16384,65536,262144

``--bench import``: per size N (scenes `city_N/scene.ply` + `labels.npy` in --data, made by `qg synth
city` when missing), `qg tile --max-per-tile K --labels` in a child process, peak RSS from wait4's
ru_maxrss and wall time; with --old, the same command from an untouched checkout (cwd and PYTHONPATH
there), the old and new runs alternating (--repeat pairs) so both see the same minutes of a machine
whose speed drifts. Each store is deleted after its run (disk). Prints one JSON line per run.

``--bench codecs``: each store of --stores is copied with its tiles' arrays re-encoded (every codec of
``CODECS`` x every --chunks row count; crc32c always last), then `TileStore.load_tile` of every tile
(own rows, ghosts, verify on) is timed warm (the page cache holds the files: decode cost, not disk),
best of --repeat; bytes on disk of tiles/ and the re-encode (write) time beside it.

Render mode:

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


LAST_CPU_S = [0.0]  # user + system seconds of the last child (load-independent, unlike wall time)


def run_child(argv: list[str], *, cwd: Path = ROOT, env: dict | None = None) -> tuple[float, float, str]:
    """(peak RSS MiB, wall s, stdout) of a child process; its CPU seconds in ``LAST_CPU_S[0]``."""
    t = time.perf_counter()
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=cwd, text=True, env=env)
    out = p.stdout.read()
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"failed ({status}): {' '.join(argv)}")
    LAST_CPU_S[0] = ru.ru_utime + ru.ru_stime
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
        from qg_dist.sortlast.render import render_store

        from qg_dist.sortlast.cache import TileCache

        store = open_store(args.path)
        render_store(store, cams[0].scaled(0.03))
        for cam in cams:
            stats: dict = {}
            t = time.perf_counter()
            render_store(store, cam, stats=stats)
            row = {"view": cam.name, "render_s": time.perf_counter() - t,
                   **{k: v for k, v in stats.items() if k != "drawn"}}
            cache = TileCache(store, 8 << 30)  # every tile the view reads, kept with its prepared rows
            render_store(store, cam, cache=cache)
            t = time.perf_counter()
            render_store(store, cam, cache=cache)
            row["cached_s"] = time.perf_counter() - t
            out.append(row)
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


def scene_dir(data: Path, n: int) -> Path:
    d = data / f"city_{n}"
    if not (d / "scene.ply").exists():
        subprocess.run(QG + ["synth", "city", "--gaussians", str(n), "--out", str(d), "-q"], cwd=ROOT, check=True)
    return d


def bench_import(args) -> int:
    """`qg tile` peak RSS and wall time per size, new code and (--old) the starting checkout, paired."""
    import shutil

    data = Path(args.data).resolve()  # the old code runs from another folder
    out = Path(args.out_dir or data).resolve()
    out.mkdir(parents=True, exist_ok=True)
    old_sizes = {int(float(s)) for s in args.old_sizes.split(",")} if args.old and args.old_sizes else set()
    rows = []
    for n in [int(float(s)) for s in args.sizes.split(",")]:
        d = scene_dir(data, n)
        for rep in range(args.repeat):
            for code in (["old", "new"] if n in old_sizes else ["new"]):
                store = out / f"bench_import_{code}_{n}.zarr"
                shutil.rmtree(store, ignore_errors=True)
                shutil.rmtree(f"{store}.partial", ignore_errors=True)
                argv = QG + ["tile", str(d / "scene.ply"), "--out", str(store), "--max-per-tile",
                             str(args.max_per_tile), "--labels", str(d / "labels.npy")]
                cwd, env = ROOT, None
                if code == "old":
                    cwd, env = Path(args.old), {**os.environ, "PYTHONPATH": str(args.old)}
                else:
                    argv += args.tile_args
                rss, wall, msg = run_child(argv, cwd=cwd, env=env)
                r = {"n": n, "code": code, "rep": rep, "peak_rss_mib": round(rss, 1), "wall_s": round(wall, 1),
                     "cpu_s": round(LAST_CPU_S[0], 1),
                     "msg": msg.strip().splitlines()[-1] if msg.strip() else "",
                     "store_gb": round(sum(f.stat().st_size for f in store.rglob("*") if f.is_file()) / 1e9, 3),
                     "load": os.getloadavg()[0], "time": datetime.datetime.now().strftime("%H:%M:%S")}
                print(json.dumps(r), flush=True)
                rows.append(r)
                shutil.rmtree(store, ignore_errors=True)
    print("| N | code | run | wall s | CPU s | peak RSS MiB | store GB | load avg | message |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['n']:,} | {r['code']} | {r['rep'] + 1} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | "
              f"{r['peak_rss_mib']:.0f} | {r['store_gb']:.2f} | {r['load']:.1f} | {r['msg']} |")
    return 0


def codecs():
    """name -> compressors before crc32c: the candidates for the tiles' arrays."""
    from zarr.codecs import BloscCodec, ZstdCodec

    return {
        "none": [],
        "zstd-1": [ZstdCodec(level=1)],
        "zstd-3": [ZstdCodec(level=3)],
        "zstd-9": [ZstdCodec(level=9)],
        "blosc-lz4-shuffle-5": [BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")],
        "blosc-lz4-bitshuffle-5": [BloscCodec(cname="lz4", clevel=5, shuffle="bitshuffle")],
        "blosc-zstd-shuffle-1": [BloscCodec(cname="zstd", clevel=1, shuffle="shuffle")],
        "blosc-zstd-shuffle-3": [BloscCodec(cname="zstd", clevel=3, shuffle="shuffle")],
        "blosc-lz4hc-shuffle-5": [BloscCodec(cname="lz4hc", clevel=5, shuffle="shuffle")],
    }


def _recode(src: Path, dst: Path, comps: list, rows: int) -> float:
    """Copy store ``src`` to ``dst`` with every tile array re-encoded; seconds spent writing the arrays."""
    import shutil
    import warnings

    import zarr
    from zarr.codecs import Crc32cCodec

    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(src, dst)
    root = zarr.open_group(str(dst), mode="r+")
    spent = 0.0

    def walk(g):
        nonlocal spent
        for k, v in list(g.members()):
            if isinstance(v, zarr.Array):
                data = v[...]
                t = time.perf_counter()
                g.create_array(k, shape=v.shape, dtype=v.dtype, chunks=(max(1, min(rows, v.shape[0])),) + v.shape[1:],
                               compressors=[*comps, Crc32cCodec()], fill_value=v.fill_value, overwrite=True)[...] = data
                spent += time.perf_counter() - t
            else:
                walk(v)

    for t in root["tiles"].group_keys():
        walk(root["tiles"][t])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        zarr.consolidate_metadata(str(dst))
    return spent


def bench_codecs(args) -> int:
    """Re-encode, then time the loads round-robin (every repeat loads every variant once, so all of them
    see the same minutes); best wall time and best CPU time (all threads) of the repeats."""
    import shutil

    from qg_dist.store import open_store

    out = Path(args.out_dir or args.data)
    out.mkdir(parents=True, exist_ok=True)
    variants = []
    for src in [Path(p) for p in args.stores.split(",")]:
        for chunk in [int(c) for c in args.chunks.split(",")]:
            for name, comps in codecs().items():
                if args.codecs and name not in args.codecs.split(","):
                    continue
                dst = out / f"codec_{src.stem}_{name}_{chunk}.zarr"
                write_s = _recode(src, dst, comps, chunk)
                st = open_store(dst)
                size = sum(f.stat().st_size for f in (dst / "tiles").rglob("*") if f.is_file())
                variants.append({"store": src.name, "sh_degree": st.sh_degree, "tiles": st.n_tiles,
                                 "rows": int(st.index.count.sum() + st.index.ghost_count.sum()), "codec": name,
                                 "chunk_rows": chunk, "bytes": size, "write_s": write_s, "path": str(dst),
                                 "wall": [], "cpu": []})
    for _ in range(args.repeat):
        for v in variants:
            st = open_store(v["path"])
            t, c = time.perf_counter(), time.process_time()
            for i in range(st.n_tiles):
                st.load_tile(i)
            v["wall"].append(time.perf_counter() - t)
            v["cpu"].append(time.process_time() - c)
    for v in variants:
        shutil.rmtree(v.pop("path"))
        v.update(load_s=min(v["wall"]), cpu_s=min(v["cpu"]), bytes_per_gaussian=v["bytes"] / v["rows"])
        print(json.dumps(v), flush=True)
    print(f"(best of {args.repeat} round-robin repeats; load avg at the end {os.getloadavg()[0]:.1f})")
    print("| store (SH) | chunk rows | codec | MB on disk | bytes / Gaussian | load ms, wall "
          "| load ns / Gaussian, wall | CPU ns / Gaussian | write s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in variants:
        print(f"| {r['store']} ({r['sh_degree']}) | {r['chunk_rows']:,} | {r['codec']} | {r['bytes'] / 1e6:.1f} | "
              f"{r['bytes_per_gaussian']:.1f} | {r['load_s'] * 1e3:.0f} | {r['load_s'] / r['rows'] * 1e9:.0f} | "
              f"{r['cpu_s'] / r['rows'] * 1e9:.0f} | {r['write_s']:.2f} |")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bench", choices=["render", "import", "codecs"], default="render")
    ap.add_argument("--old", help="--bench import: an untouched checkout to run the old `qg tile` from")
    ap.add_argument("--old-sizes", default="", help="--bench import: sizes to run the old code at too")
    ap.add_argument("--repeat", type=int, default=1, help="--bench import: runs (pairs) per size; codecs: load repeats")
    ap.add_argument("--out-dir", help="--bench import/codecs: where stores are written (default --data)")
    ap.add_argument("--tile-arg", dest="tile_args", action="append", default=[],
                    help="--bench import: extra argument for the new `qg tile` (repeatable)")
    ap.add_argument("--stores", help="--bench codecs: stores to re-encode (comma separated)")
    ap.add_argument("--chunks", default="16384,65536,262144", help="--bench codecs: chunk row counts")
    ap.add_argument("--codecs", default="", help="--bench codecs: only these codec names (comma separated)")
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
    if args.bench == "import":
        return bench_import(args)
    if args.bench == "codecs":
        return bench_codecs(args)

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
             "reading every tile from the store (no cache), then again with the tiles it read cached (loaded and "
             "prepared once) vs `render` of the scene already in memory (the scene's load time is listed apart).", "",
             "| N | tiles | STORE peak RSS MiB | SCENE peak RSS MiB | STORE wall s | SCENE wall s | max_id equal |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['n']:,} | {r['tiles']} | {r['store_rss']:.0f} | {r['mono_rss']:.0f} | {r['store_wall']:.1f} | "
                     f"{r['mono_wall']:.1f} | {r['ids_equal']:.4%} |")
    lines += ["", "Per-view render time (the call alone; JIT warmed up) and frustum culling (tiles skipped from the "
                  "index or by their splat footprint, never read / never drawn):", "",
              "| N | view | tiled s | tiles cached s | mono s (scene load s) | tiled / mono | cached / mono | "
              "tiles rendered / culled | culling rate |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        for st, mo in zip(r["store_time"], r["mono_time"]):
            culled = st["skipped_by_index"] + st["skipped_by_splats"]
            lines.append(f"| {r['n']:,} | {st['view']} | {st['render_s']:.2f} | {st['cached_s']:.2f} | "
                         f"{mo['render_s']:.2f} ({mo['load_s']:.1f}) | {st['render_s'] / mo['render_s']:.1f}x | "
                         f"{st['cached_s'] / mo['render_s']:.2f}x | {st['rendered']} / {culled} | "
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
