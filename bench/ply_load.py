"""Peak memory and time of loading a large Inria PLY into a GaussianScene, by reader.

    .venv/bin/python bench/ply_load.py --n 10000000 --sh-degree 0 [--out bench/results/formats.md]

Writes a random N-Gaussian PLY (streamed through PlyWriter), warms the page cache, then loads it once per
reader in a fresh subprocess and reports wall time and peak RSS (VmHWM, which counts touched
memory-mapped pages too) against the file size. "import RSS" is the interpreter with the reader's
modules imported, before the load. Every reader ends with the scene's columns in memory: those that hand
back views into one big buffer are also measured after copying to contiguous columns, which is what a
GaussianScene consumer (render kernels, tile store) needs.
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

READERS = {
    "qg chunked readinto (read_ply)": "qg",
    "qg load_scene (read_ply + validate)": "qg_validate",
    "gsply.plyread (views into one buffer)": "gsply_views",
    "gsply.plyread + contiguous columns": "gsply_copy",
    "plyfile PlyData.read (mmap) + columns": "plyfile",
    "np.memmap + columns": "memmap",
    "np.fromfile whole + columns": "fromfile",
}


def make_file(path: Path, n: int, degree: int) -> float:
    from qg_dist.scene.model import GaussianScene
    from qg_dist.scene.ply_write import PlyWriter

    rng = np.random.default_rng(0)
    t = time.perf_counter()
    block = 1 << 20
    with PlyWriter(path, n, degree) as w:
        for lo in range(0, n, block):
            m = min(block, n - lo)
            w.write(GaussianScene(
                positions=rng.standard_normal((m, 3), np.float32) * 10,
                scales=rng.standard_normal((m, 3), np.float32) - 4,
                quats=rng.standard_normal((m, 4), np.float32) + np.float32(0.01),
                opacity=rng.standard_normal(m, np.float32),
                sh=rng.standard_normal((m, (degree + 1) ** 2, 3), np.float32) * 0.3,
            ))
    return time.perf_counter() - t


def _columns_from_records(rec) -> object:
    """Copy a structured [N] record array (Inria fields) into GaussianScene columns."""
    from qg_dist.scene.model import GaussianScene

    n = len(rec)
    k = sum(1 for f in rec.dtype.names if f.startswith("f_rest_")) // 3
    sh = np.empty((n, k + 1, 3), np.float32)
    for c in range(3):
        sh[:, 0, c] = rec[f"f_dc_{c}"]
        for j in range(k):
            sh[:, 1 + j, c] = rec[f"f_rest_{c * k + j}"]
    pos = np.empty((n, 3), np.float32)
    sc = np.empty((n, 3), np.float32)
    q = np.empty((n, 4), np.float32)
    for i, a in enumerate("xyz"):
        pos[:, i] = rec[a]
        sc[:, i] = rec[f"scale_{i}"]
    for i in range(4):
        q[:, i] = rec[f"rot_{i}"]
    return GaussianScene(positions=pos, scales=sc, quats=q, opacity=np.array(rec["opacity"], np.float32), sh=sh)


def peak_rss() -> int:
    """Peak RSS of this process's address space in bytes (VmHWM). ru_maxrss would also count the parent's
    RSS at fork time (Linux carries it over exec), so it is not used."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def worker(method: str, path: str) -> None:
    if method.startswith("qg"):
        from qg_dist.scene.io import load_scene
        from qg_dist.scene.ply_read import read_ply
    elif method.startswith("gsply"):
        import gsply
    elif method == "plyfile":
        import plyfile
    from qg_dist.scene.model import GaussianScene
    from qg_dist.scene.ply_read import read_ply_header

    hdr = read_ply_header(path)
    base = peak_rss()
    t = time.perf_counter()
    if method == "qg":
        scene = read_ply(path)
    elif method == "qg_validate":
        scene = load_scene(path)
    elif method in ("gsply_views", "gsply_copy"):
        g = gsply.plyread(path)
        if method == "gsply_copy":
            n = g.means.shape[0]
            sh = np.empty((n, 1 + g.shN.shape[1], 3), np.float32)
            sh[:, 0] = g.sh0
            sh[:, 1:] = g.shN
            scene = GaussianScene(positions=np.ascontiguousarray(g.means), scales=np.ascontiguousarray(g.scales),
                                  quats=np.ascontiguousarray(g.quats), opacity=np.ascontiguousarray(g.opacities),
                                  sh=sh)
        else:
            scene = g
    elif method == "plyfile":
        rec = plyfile.PlyData.read(path)["vertex"].data  # memory-mapped by default for binary files
        scene = _columns_from_records(rec)
    elif method == "memmap":
        rec = np.memmap(path, dtype=hdr.vertex_dtype, mode="r", offset=hdr.data_offset, shape=(hdr.n_vertices,))
        scene = _columns_from_records(rec)
    elif method == "fromfile":
        with open(path, "rb") as f:
            f.seek(hdr.data_offset)
            rec = np.fromfile(f, dtype=hdr.vertex_dtype, count=hdr.n_vertices)
        scene = _columns_from_records(rec)
    else:
        raise SystemExit(f"unknown method {method}")
    dt = time.perf_counter() - t
    peak = peak_rss()
    assert len(scene) if hasattr(scene, "__len__") else True
    print(json.dumps({"seconds": dt, "peak": peak, "base": base}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=10_000_000)
    ap.add_argument("--sh-degree", type=int, default=0)
    ap.add_argument("--path", default="/tmp/qg_bench_ply_load.ply")
    ap.add_argument("--repeats", type=int, default=2, help="runs per reader; min time and max RSS reported")
    ap.add_argument("--keep", action="store_true", help="keep the generated PLY")
    ap.add_argument("--out", help="also write the markdown report here")
    ap.add_argument("--worker", nargs=2, metavar=("METHOD", "PATH"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(*args.worker)
        return

    path = Path(args.path)
    t_write = make_file(path, args.n, args.sh_degree)
    size = path.stat().st_size
    with open(path, "rb") as f:  # warm the page cache so every reader sees the same (RAM-speed) disk
        while f.read(64 << 20):
            pass
    rows = []
    for label, method in READERS.items():
        runs = []
        for _ in range(args.repeats):
            out = subprocess.run([sys.executable, __file__, "--worker", method, str(path)],
                                 capture_output=True, text=True, cwd=ROOT)
            if out.returncode:
                raise SystemExit(f"{method} failed:\n{out.stderr}")
            runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
        sec = min(r["seconds"] for r in runs)
        peak = max(r["peak"] for r in runs)
        base = min(r["base"] for r in runs)
        rows.append((label, sec, peak, base))
    if not args.keep:
        path.unlink()

    mb = 1 << 20
    lines = [
        f"## Inria PLY load: {args.n:,} Gaussians, SH degree {args.sh_degree}, file {size / mb:,.0f} MiB",
        "",
        f"Command: `.venv/bin/python bench/ply_load.py --n {args.n} --sh-degree {args.sh_degree}`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, "
        f"{os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.0f} GiB, "
        f"Python {platform.python_version()}, numpy {np.__version__}; "
        f"date {datetime.date.today().isoformat()}; page cache warm, best of {args.repeats} runs.  ",
        f"Writing the file with PlyWriter (streamed, 1M-row blocks) took {t_write:.2f} s.",
        "",
        "| reader | time (s) | peak RSS (MiB) | peak / file size | import RSS (MiB) | within 1.5x |",
        "|---|---:|---:|---:|---:|:--:|",
    ]
    for label, sec, peak, base in rows:
        ratio = peak / size
        lines.append(f"| {label} | {sec:.2f} | {peak / mb:,.0f} | {ratio:.2f} | {base / mb:,.0f} | "
                     f"{'yes' if ratio < 1.5 else 'no'} |")
    report = "\n".join(lines) + "\n"
    print(report)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        with open(args.out, "a") as f:
            f.write("\n" + report)


if __name__ == "__main__":
    main()
