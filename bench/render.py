"""Rasterizer benchmark: seconds per view, throughput, per-stage split and peak memory, warm.

    python bench/render.py                                   # synthetic city: 1e5, 1e6 Gaussians x 512^2, 1024^2
    python bench/render.py --sizes 1000000 --res 1024 --torch   # also time the torch backend (CPU) once
    python bench/render.py --scene scene.ply [--cameras cameras.json --view 0] --res 1024
    python bench/render.py --out bench/results/render.md      # append the table (with command, machine, date)

Each (scene, resolution) runs in a fresh child process, so its peak RSS (``ru_maxrss``) is its own:
the child loads the scene, prepares it (:func:`qg_dist.render.cpu.prepare`, reported apart), renders once
to warm up (numba compiles or loads its cache), then times ``--repeats`` renders and reports the median.

Throughput, per view:
- *evals/s*: splat-pixel candidates of the blend loop (pixels of a splat's rect in a tile, on the rows
  that meet its alpha >= 1/255 ellipse; since 2026-12-15 each such row is one 16-lane vector loop, and
  before that date saturated pixels were not counted), per second of the blend stage;
- *blends/s*: Gaussian-pixel pairs actually blended (the sum over pixels of the number of Gaussians with
  w > 0), per second of the whole view;
- *N*px/s*: Gaussians times pixels per second of the whole view (the work of a rasterizer that neither
  culls nor tiles; only a size-independent yardstick).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from qg_dist.cameras.model import Camera  # noqa: E402
from qg_dist.scene.model import GaussianScene  # noqa: E402

STAGES = ("cull", "sort", "project", "bin", "blend")


# -- synthetic city ---------------------------------------------------------------------------------------


def _quat_from_normal(n: np.ndarray, rng) -> np.ndarray:  # [N, 3] unit normals -> wxyz taking z to n
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(np.broadcast_to(z, n.shape), n)
    s = np.linalg.norm(axis, axis=1)
    ang = np.arctan2(s, n @ z)
    axis = np.where(s[:, None] > 1e-9, axis / np.maximum(s, 1e-12)[:, None], np.array([1.0, 0.0, 0.0]))
    q1 = np.concatenate([np.cos(ang / 2)[:, None], axis * np.sin(ang / 2)[:, None]], axis=1)
    phi = rng.uniform(0, np.pi, len(n))  # random spin about the normal
    q2 = np.stack([np.cos(phi), np.zeros_like(phi), np.zeros_like(phi), np.sin(phi)], axis=1)
    w1, v1, w2, v2 = q1[:, :1], q1[:, 1:], q2[:, :1], q2[:, 1:]
    return np.concatenate([w1 * w2 - np.sum(v1 * v2, axis=1, keepdims=True), w1 * v2 + w2 * v1 + np.cross(v1, v2)], 1)


def city_scene(n: int, *, seed: int = 0, extent: float = 200.0, layers: float = 2.5, sh_degree: int = 3) -> GaussianScene:
    """Gaussians on the surfaces of a synthetic city: a ground plane and 120 box buildings filling an
    ``extent`` m square. Flat Gaussians (thin along the normal, random anisotropy and spin) sized so their
    1-sigma discs cover the surface ``layers`` deep; 85% nearly opaque; SH of degree ``sh_degree``."""
    rng = np.random.default_rng(seed)
    half = extent / 2
    nb = 120
    cx, cy = rng.uniform(-half * 0.9, half * 0.9, (2, nb))
    wx, wy = rng.uniform(6, 20, (2, nb))
    hz = rng.lognormal(np.log(15), 0.6, nb).clip(4, 80)
    e = np.eye(3)
    faces = [(np.array([-half, -half, 0.0]), extent * e[0], extent * e[1], e[2])]  # (origin, edge, edge, normal)
    for i in range(nb):
        x0, x1, y0, y1, h = cx[i] - wx[i] / 2, cx[i] + wx[i] / 2, cy[i] - wy[i] / 2, cy[i] + wy[i] / 2, hz[i]
        faces += [
            (np.array([x0, y0, h]), wx[i] * e[0], wy[i] * e[1], e[2]),
            (np.array([x0, y0, 0]), wx[i] * e[0], h * e[2], -e[1]),
            (np.array([x0, y1, 0]), wx[i] * e[0], h * e[2], e[1]),
            (np.array([x0, y0, 0]), wy[i] * e[1], h * e[2], -e[0]),
            (np.array([x1, y0, 0]), wy[i] * e[1], h * e[2], e[0]),
        ]
    areas = np.array([np.linalg.norm(np.cross(f[1], f[2])) for f in faces])
    counts = rng.multinomial(n, areas / areas.sum())
    rep = lambda k: np.concatenate([np.repeat(f[k][None], c, 0) for f, c in zip(faces, counts)])  # noqa: E731
    o, eu, ev, nrm = rep(0), rep(1), rep(2), rep(3)
    a, b = rng.uniform(size=(2, n, 1))
    pos = o + a * eu + b * ev + nrm * rng.normal(0, 0.02, (n, 1))
    s = np.sqrt(layers * areas.sum() / n / np.pi)  # n * pi s^2 = layers * area
    lin = s * rng.lognormal(0, 0.35, (n, 2))
    scales = np.log(np.concatenate([lin, np.full((n, 1), s * 0.05)], axis=1))
    opacity = np.where(rng.uniform(size=n) < 0.85, rng.normal(4.0, 1.0, n), rng.normal(-1.0, 1.5, n))
    base = rng.uniform(0.1, 0.9, (n, 1, 3))
    base = np.where(nrm[:, 2:3, None] > 0.5, base * np.array([0.6, 0.8, 0.5]), base)
    k = (sh_degree + 1) ** 2
    sh = np.concatenate([(base - 0.5) / 0.28209479177387814, rng.normal(0, 0.05, (n, k - 1, 3))], axis=1)
    f = np.float32
    return GaussianScene(pos.astype(f), scales.astype(f), _quat_from_normal(nrm, rng).astype(f), opacity.astype(f),
                         sh.astype(f))


def aerial_camera(res: int, extent: float = 200.0) -> Camera:
    """Oblique aerial view of the whole city (sees ~80% of its Gaussians, ~75% of pixels covered)."""
    return Camera.look_at("aerial", [-0.42 * extent, -0.55 * extent, 0.42 * extent], [0.0, 0.0, 0.0],
                          width=res, height=res, fov_x_deg=60.0)


# -- one configuration, in a child process ------------------------------------------------------------------


def rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def child(args) -> None:
    from qg_dist.render.cpu import prepare, render_partial_cpu

    if args.scene.endswith(".npz"):
        z = np.load(args.scene)
        scene = GaussianScene(z["positions"], z["scales"], z["quats"], z["opacity"], z["sh"])
        cam = aerial_camera(args.res[0])
    else:
        from qg_dist.cameras.inria_json import read_cameras_json
        from qg_dist.scene.io import load_scene

        scene = load_scene(args.scene)
        if args.cameras:
            c = read_cameras_json(args.cameras)[args.view]
            cam = c.scaled(args.res[0] / c.width)
        else:  # no cameras: an oblique view of the whole scene
            lo, hi = scene.bounds()
            centre, size = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
            cam = Camera.look_at("bench", centre + np.array([0.4, -1.0, 0.5]) * 0.6 * size, centre,
                                 width=args.res[0], height=args.res[0])
    rss_scene = rss_mib()
    prepare(scene)  # warm (numba cache)
    t = time.perf_counter()
    ps = prepare(scene)
    t_prepare = time.perf_counter() - t
    render_partial_cpu(ps, cam)  # warm up
    runs, cpu, stages = [], [], []
    for _ in range(args.repeats):
        tm = {}
        c0, t0 = time.process_time(), time.perf_counter()
        out = render_partial_cpu(ps, cam, timings=tm)
        runs.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        stages.append(tm)
    row = dict(
        n=len(scene), res=f"{cam.width}x{cam.height}", s=statistics.median(runs), s_min=min(runs),
        cpu_s=statistics.median(cpu), split={k: statistics.median(s[k] for s in stages) for k in STAGES},
        visible=stages[0]["visible"], pairs=stages[0]["pairs"], evals=stages[0]["evals"], blends=stages[0]["blends"],
        prepare=t_prepare, rss_scene=rss_scene, rss=rss_mib(), coverage=float((out.transmittance < 0.5).mean()),
        load=os.getloadavg()[0],
    )
    if args.torch:
        from qg_dist.render.torch_backend import render_partial_torch

        t = time.perf_counter()
        render_partial_torch(scene, cam, device="cpu")
        row["torch_s"] = time.perf_counter() - t
    print("RESULT " + json.dumps(row), flush=True)


# -- driver ---------------------------------------------------------------------------------------------------


def cpu_model() -> str:
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def table(rows, argv, repeats) -> str:
    lines = [
        f"Command: `python bench/render.py {' '.join(argv)}`  ",
        f"Machine: {cpu_model()}, {os.cpu_count()} cores; numba {__import__('numba').__version__}, "
        f"numpy {np.__version__}; {datetime.date.today().isoformat()}. Numba backend, warm (scene prepared "
        f"once, compiled), median of {repeats} views.",
        "",
        "| scene | N | image | s/view | CPU s | cull | sort | project | bin | blend | visible | tile pairs "
        "| evals/s | blends/s | N*px/s | prepare s | RSS scene / peak MiB | load | torch CPU s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        sp = r["split"]
        npx = np.prod([int(v) for v in r["res"].split("x")])
        torch_s = f"{r['torch_s']:.1f}" if "torch_s" in r else "-"
        lines.append(
            f"| {r['scene']} | {r['n']:,} | {r['res']} | {r['s']:.3f} | {r['cpu_s']:.2f} | "
            + " | ".join(f"{sp[k]:.3f}" for k in STAGES)
            + f" | {r['visible']:,} | {r['pairs']:,} | {r['evals'] / sp['blend']:.2e} | {r['blends'] / r['s']:.2e} | "
            f"{r['n'] * npx / r['s']:.2e} | {r['prepare']:.2f} | {r['rss_scene']:.0f} / {r['rss']:.0f} | "
            f"{r['load']:.1f} | {torch_s} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--res", type=int, nargs="+", default=[512, 1024])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--scene", help="Inria PLY instead of the synthetic city")
    ap.add_argument("--cameras", help="Inria cameras.json (with --scene; default: an oblique view of it)")
    ap.add_argument("--view", type=int, default=0)
    ap.add_argument("--torch", action="store_true", help="also time the torch backend on CPU, once per case")
    ap.add_argument("--out", help="append the markdown table to this file")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--make-city", nargs=2, metavar=("N", "NPZ"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.make_city:
        sc = city_scene(int(args.make_city[0]))
        np.savez(args.make_city[1], positions=sc.positions, scales=sc.scales, quats=sc.quats, opacity=sc.opacity,
                 sh=sc.sh)
        return 0
    if args.child:
        child(args)
        return 0

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.scene:
            cases = [(Path(args.scene).name, args.scene)]
        else:
            cases = []
            for n in args.sizes:  # generated in a child too, so this driver stays small (ru_maxrss is inherited)
                path = os.path.join(tmp, f"city_{n}.npz")
                t = time.perf_counter()
                subprocess.run([sys.executable, __file__, "--make-city", str(n), path], check=True)
                print(f"# city {n:,}: generated in {time.perf_counter() - t:.1f} s", flush=True)
                cases.append((f"city {n:.0e}", path))
        for name, path in cases:
            for res in args.res:
                cmd = [sys.executable, __file__, "--child", "--scene", path, "--res", str(res),
                       "--repeats", str(args.repeats), "--view", str(args.view)]
                if args.cameras:
                    cmd += ["--cameras", args.cameras]
                if args.torch:
                    cmd.append("--torch")
                res_out = subprocess.run(cmd, capture_output=True, text=True)
                line = [ln for ln in res_out.stdout.splitlines() if ln.startswith("RESULT ")]
                if res_out.returncode or not line:
                    sys.stderr.write(res_out.stdout + res_out.stderr)
                    return 1
                row = json.loads(line[0][7:]) | {"scene": name}
                rows.append(row)
                print(json.dumps(row), flush=True)
    text = table(rows, argv, args.repeats)
    print(text)
    if args.out:
        with open(args.out, "a") as fh:
            fh.write(text + "\n\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
