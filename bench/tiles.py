"""Sort-last tile rendering vs the single-pass render on a synthetic city, and what the import costs.

    python bench/tiles.py                                  # 10^6-Gaussian city, K = 65,536 (16 tiles), 4 views
    python bench/tiles.py --gaussians 300000 --max-per-tile 20000 --views 2 --scale 0.5
    python bench/tiles.py --scene scene.ply --cameras cameras.json
    python bench/tiles.py --part-rows 131072 --no-write        # the same through a sampled kd top (8+ parts)

Steps: (1) the scene: ``qg synth city`` into ``--data`` (kept for reruns), else a random surface city
(bench/render.py); (2) ``import_scene`` in a child process (its time and peak RSS); (3) per view, the
monolithic CPU render of the whole scene and ``render_store`` (tiles streamed from the store, kd order,
footprint culling), then RGB PSNR (peak 1, black background), identical max-weight ids, and the tiles
culled; (4) the cost of wall-straddling Gaussians: their share, and the same comparison with them
removed from both renders (what a RetinaGS-style assignment would buy at most).
Writes bench/results/tiles.md (figures + the command) unless --no-write.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def child_import(args) -> int:
    """Run one import in this (child) process and print its figures as JSON."""
    from qg_dist.store.writer import import_scene

    t = time.perf_counter()
    from qg_dist.store.partition import DEFAULT_PART_ROWS

    res = import_scene(args.scene, args.store, max_per_tile=args.max_per_tile, overwrite=True,
                       part_rows=args.part_rows or DEFAULT_PART_ROWS)
    print(json.dumps({"seconds": time.perf_counter() - t, "peak_rss_mib": peak_rss_mib(), "n_tiles": res.n_tiles,
                      "n": res.n_gaussians, "n_parts": res.n_parts, "stages": res.stage_seconds}))
    return 0


def ensure_scene(args) -> tuple[Path, Path | None]:
    if args.scene:
        return Path(args.scene), Path(args.cameras) if args.cameras else None
    d = Path(args.data) / f"city_{args.gaussians}"
    ply, cams = d / "scene.ply", d / "cameras.json"
    if ply.exists() and cams.exists():
        return ply, cams
    try:
        subprocess.run([sys.executable, "-m", "qg_dist.cli.main", "synth", "city", "-n", str(args.gaussians),
                        "--seed", "0", "--out", str(d), "--quiet"], check=True, cwd=ROOT)
        return ply, cams
    except (subprocess.CalledProcessError, OSError):
        from render import city_scene  # bench/render.py: random surface city

        from qg_dist.scene.ply_write import write_ply

        d.mkdir(parents=True, exist_ok=True)
        write_ply(ply, city_scene(args.gaussians, sh_degree=0))
        return ply, None


def views(cams_path: Path | None, scene, n: int, scale: float):
    from qg_dist.cameras.model import Camera

    if cams_path is not None:
        from qg_dist.cameras.inria_json import read_cameras_json

        cams = read_cameras_json(cams_path)
        pick = [cams[i] for i in np.linspace(0, len(cams) - 1, n).round().astype(int)]
    else:
        lo, hi = scene.bounds()
        c, ext = (lo + hi) / 2, float((hi - lo).max())
        pick = [Camera.look_at(f"v{i}", c + ext * np.array([np.cos(a) * 0.6, np.sin(a) * 0.6, 0.45]), c,
                               width=960, height=540) for i, a in enumerate(np.linspace(0, 2 * np.pi, n, endpoint=False))]
    return [p.scaled(scale) if scale != 1 else p for p in pick]


def compare(mono, tiled) -> dict:
    cov = (mono.max_id >= 0) | (tiled.max_id >= 0)
    mse = float(np.mean((mono.color.astype(np.float64) - tiled.color) ** 2))
    return {
        "psnr_db": float("inf") if mse == 0 else -10 * np.log10(mse),
        "ids_same_all": float(np.mean(mono.max_id == tiled.max_id)),
        "ids_same_covered": float(np.mean(mono.max_id[cov] == tiled.max_id[cov])) if cov.any() else 1.0,
        "px_off_1_255": float(np.mean(np.abs(mono.color - tiled.color).max(-1) > 1 / 255)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gaussians", type=int, default=1_000_000)
    ap.add_argument("--max-per-tile", type=int, default=65_536)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--part-rows", type=int, default=0,
                    help="import as kd parts of about this many rows (0: the default; small: a sampled top)")
    ap.add_argument("--scale", type=float, default=1.0, help="resolution factor on the cameras")
    ap.add_argument("--scene", help="use this scene instead of a synthetic city")
    ap.add_argument("--cameras", help="cameras.json for --scene")
    ap.add_argument("--data", default=str(ROOT / "storage" / "data" / "bench_tiles"))
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--child-import", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--store", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child_import:
        return child_import(args)

    from qg_dist.render.cpu import prepare, render_partial_cpu
    from qg_dist.scene.io import load_scene
    from qg_dist.store.reader import open_store
    from qg_dist.store.tile import Tile, straddles_wall
    from qg_dist.sortlast.render import render_store, render_tiled

    ply, cams_path = ensure_scene(args)
    store_path = Path(args.data) / f"{ply.parent.name}_K{args.max_per_tile}.zarr"
    out = subprocess.run([sys.executable, __file__, "--child-import", "--scene", str(ply), "--store", str(store_path),
                          "--max-per-tile", str(args.max_per_tile), "--part-rows", str(args.part_rows)],
                         check=True, capture_output=True, text=True)
    imp = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"import: {imp['n']:,} Gaussians -> {imp['n_tiles']} tiles ({imp['n_parts']} parts) in "
          f"{imp['seconds']:.1f} s, peak RSS {imp['peak_rss_mib']:.0f} MiB; stages {imp['stages']}")

    scene = load_scene(ply)
    store = open_store(store_path)
    owner = np.asarray(store._root["index"]["owner"][...])
    strad = straddles_wall(store.tree, scene, owner)
    keep = np.flatnonzero(~strad)
    ps_all, ps_keep = prepare(scene), prepare(scene.subset(keep))
    tiles = {t: store.load_tile(t, ghosts=False) for t in range(store.n_tiles)}
    plain_tiles = tiles
    kept_tiles = {}
    for t, tl in tiles.items():
        m = ~strad[tl.source_index]
        kept_tiles[t] = Tile(t, tl.scene.subset(m), tl.source_index[m])
    cams = views(cams_path, scene, args.views, args.scale)
    render_partial_cpu(ps_all, cams[0])  # warm up (numba)

    rows = []
    for cam in cams:
        t = time.perf_counter()
        mono = render_partial_cpu(ps_all, cam)
        t_mono = time.perf_counter() - t
        stats: dict = {}
        t = time.perf_counter()
        tiled = render_store(store, cam, stats=stats)
        t_tiled = time.perf_counter() - t
        r = {"view": cam.name, "res": f"{cam.width}x{cam.height}", "mono_s": t_mono, "tiled_s": t_tiled, **stats,
             **compare(mono, tiled)}
        t = time.perf_counter()
        plain = render_tiled(store.tree, store.index, plain_tiles.__getitem__, cam)
        r["plain_s"] = time.perf_counter() - t
        r["plain"] = compare(mono, plain)
        mono_k = render_partial_cpu(ps_keep, cam, ids=keep.astype(np.int64))
        tiled_k = render_tiled(store.tree, store.index, kept_tiles.__getitem__, cam)
        r["no_straddlers"] = compare(mono_k, tiled_k)
        rows.append(r)
        print(f"{cam.name}: exact PSNR {r['psnr_db']:.1f} dB, ids {100 * r['ids_same_all']:.3f}%, tiles "
              f"{stats['rendered']}/{stats['tiles']}, mono {t_mono:.2f} s, tiled {t_tiled:.2f} s | plain PSNR "
              f"{r['plain']['psnr_db']:.1f} dB, ids {100 * r['plain']['ids_same_all']:.3f}% | plain without "
              f"straddlers PSNR {r['no_straddlers']['psnr_db']:.1f} dB, ids {100 * r['no_straddlers']['ids_same_all']:.3f}%")

    summary = {
        "n": len(scene), "tiles": store.n_tiles, "K": args.max_per_tile, "straddling_share": float(strad.mean()),
        "ghost_share": float(store.index.ghost_count.sum() / len(scene)),
        "shared_share": float(sum(int(store.load_tile(t).shared.sum()) for t in range(store.n_tiles)) / len(scene)),
        "import": imp, "views": rows, "peak_rss_mib_bench": peak_rss_mib(),
    }
    print(json.dumps({k: v for k, v in summary.items() if k != "views"}))
    if not args.no_write:
        write_md(summary, args, argv)
    return 0


def write_md(s: dict, args, argv) -> None:
    cmd = "python bench/tiles.py" + ("" if not argv else " " + " ".join(argv))
    try:
        cpu = next(ln.split(":", 1)[1].strip() for ln in subprocess.run(["lscpu"], capture_output=True, text=True)
                   .stdout.splitlines() if ln.startswith("Model name"))
    except (OSError, StopIteration):
        cpu = platform.processor()
    v = s["views"]
    lines = [
        "# Sort-last tile rendering vs the single-pass render",
        "",
        f"Command: `{cmd}` ({datetime.date.today().isoformat()}, {cpu}, {os.cpu_count()} cores, shared with other "
        "work; times are indicative only).",
        "",
        f"Scene: {s['n']:,} Gaussians ({'qg synth city, seed 0' if not args.scene else args.scene}), "
        f"K = {s['K']:,} -> {s['tiles']} tiles. Import (child process, `import_scene`, "
        f"{s['import']['n_parts']} part(s)): {s['import']['seconds']:.1f} s, peak RSS "
        f"{s['import']['peak_rss_mib']:.0f} MiB.",
        "",
        "**Exact sort-last** (`render_store`: own Gaussians + ghost copies, shared ones clipped to the cell,",
        f"qg_dist/sortlast/render.py). Ghost copies: {100 * s['ghost_share']:.1f}% of N extra rows; "
        f"{100 * s['shared_share']:.1f}% of the Gaussians are drawn by more than one tile.",
        "",
        "| view | res | RGB PSNR (dB) | ids identical, all px | ids identical, covered px | px off > 1/255 "
        "| tiles rendered / culled | mono s | tiled s (from store) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in v:
        lines.append(f"| {r['view']} | {r['res']} | {r['psnr_db']:.1f} | {100 * r['ids_same_all']:.3f}% | "
                     f"{100 * r['ids_same_covered']:.3f}% | {100 * r['px_off_1_255']:.3f}% | "
                     f"{r['rendered']} / {r['skipped_by_index'] + r['skipped_by_splats']} | {r['mono_s']:.2f} | "
                     f"{r['tiled_s']:.2f} |")
    lines += [
        "",
        "**What cell-straddling Gaussians cost without the fix** (plain: each tile draws only its own Gaussians "
        f"with the CPU renderer). Straddlers (3-sigma box crosses a wall of their cell): "
        f"{100 * s['straddling_share']:.2f}% of N.",
        "",
        "| view | plain: PSNR (dB) | plain: ids identical | plain: px off > 1/255 | plain s (tiles in memory) "
        "| plain, straddlers removed from both: PSNR | ids identical |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in v:
        pl, k = r["plain"], r["no_straddlers"]
        lines.append(f"| {r['view']} | {pl['psnr_db']:.1f} | {100 * pl['ids_same_all']:.3f}% | "
                     f"{100 * pl['px_off_1_255']:.3f}% | {r['plain_s']:.2f} | {k['psnr_db']:.1f} | "
                     f"{100 * k['ids_same_all']:.3f}% |")
    lines += [
        "",
        "PSNR over RGB with peak 1 on a black background (the premultiplied colours); 'covered' pixels are those",
        "where either render has a max-weight Gaussian. Tiled = `render_store`: kd front-to-back order, tiles",
        "culled from the index (own centre box + largest scale; the rays through the cell for what it draws",
        "clipped), each tile rendered over its splat",
        "footprint with a cropped camera and folded into one frame; its time includes reading and decoding",
        "the tiles from the store for every view and preparing them (no tile cache), which dominates: the",
        "exact path is the monolithic CPU rasterizer with a per-pixel clip test (qg_dist/render/cpu.py).",
        "",
    ]
    path = ROOT / "bench" / "results" / "tiles.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    print(f"wrote {path}")


if __name__ == "__main__":
    sys.exit(main())
