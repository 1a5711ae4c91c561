"""Category (``--multi``) queries: does each true instance of a category come back as one of the answer's
instances, and how fast, on labelled scenes (the 10^6 serve city and the retrieval regimes' scenes).

    python bench/category.py --scenes bench/out/city1m bench/out/retrieval/city-s640 ... \
        --arm base: --arm fused:query.multi_fusion=true --md bench/results/category.md

``--masks combo``: the annotations dilated by 4 px, 20% of the views' masks dropped and 2 blobs added per view
(bench/retrieval.py's combination). Per scene, one resident session (every query view rendered once, qg serve's warm state); per arm (a name and
``--set`` overrides) and category: the query "<category>" with multi, timed in process (the lift made afresh,
as a new text to a warm server), and per true instance of the category its best 3D IoU over the answer's
instances (1.0: some instance is exactly it; a merged pair, a split or a miss scores lower), and per returned
instance whether it is some true instance at 3D IoU >= 0.5. Reports per scene and arm the mean over true
instances, the instance counts (true / returned) and the share of the returned that match, the slowest
category; the arms' queries alternate category by category, so the VM's drift falls on all of them alike.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from qg_dist.cameras.inria_json import read_cameras_json  # noqa: E402
from qg_dist.config import Config, apply_overrides, parse_assignment  # noqa: E402
from qg_dist.run.session import QuerySession  # noqa: E402
from qg_dist.scene.labels import read_instances  # noqa: E402
from qg_dist.segment.annotations import AnnotationSegmenter, source_masks  # noqa: E402
from qg_dist.segment.degrade import Degradation  # noqa: E402
from qg_dist.sources import open_source  # noqa: E402
from hostinfo import load, machine  # noqa: E402


def arm_config(spec: str) -> tuple[str, Config]:
    """``name:sec.key=value,sec.key=value`` -> (name, the default Config with those overrides)."""
    name, _, sets = spec.partition(":")
    over: dict = {}
    for item in [s for s in sets.split(",") if s]:
        sec, key, value = parse_assignment(item)
        over.setdefault(sec, {})[key] = value
    cfg = Config()
    return name, (apply_overrides(cfg, over, "--arm") if over else cfg)


def match(labels: np.ndarray, truth_ids: list[int], answer: list[np.ndarray]) -> tuple[list[float], list[float]]:
    """(per true instance (its label id) its best 3D IoU with any of the answer's instances; per answer
    instance its best 3D IoU with any true instance of the category)."""
    t = np.asarray(truth_ids, np.int64)
    size = np.array([np.count_nonzero(labels == x) for x in t], np.float64)
    iou = np.zeros((len(t), len(answer)))
    for j, p in enumerate(answer):
        lab = labels[p]
        inter = np.array([np.count_nonzero(lab == x) for x in t], np.float64)
        iou[:, j] = inter / (size + len(p) - inter)
    best_true = iou.max(axis=1) if len(answer) else np.zeros(len(t))
    best_pred = iou.max(axis=0) if len(t) else np.zeros(len(answer))
    return best_true.tolist(), best_pred.tolist()


MASKS = {"clean": Degradation(), "combo": Degradation(dilate=4, drop=0.2, blobs=2)}  # bench/retrieval.py's


def run_scene(d: Path, arms: list[tuple[str, Config]], repeats: int, masks: str = "clean") -> list[dict]:
    source = open_source(d / "scene.ply").labelled(None)
    _, inst = read_instances(d / "instances.json")
    labels = np.load(d / "labels.npy")
    cams = read_cameras_json(d / "cameras.json")
    cats = sorted({i.category for i in inst})
    seg = AnnotationSegmenter(inst, degradation=MASKS[masks], render_masks=source_masks(source))
    rows = []
    with QuerySession(source, cams, arms[0][1], seg, resident=True) as s:
        t0 = time.perf_counter()
        s.warm(progress=False)
        print(f"[{d.name}] warm-up {time.perf_counter() - t0:.0f} s, {len(s.view_indices())} views, "
              f"{len(cats)} categories", flush=True)
        for c in cats:
            truth = [i.id for i in inst if i.category == c]
            for name, cfg in arms:
                s.cfg = cfg
                secs, res = [], None
                for _ in range(repeats):
                    s.lifter.forget()  # a new text: lifted afresh
                    t = time.perf_counter()
                    res = s.query(c, multi=True)
                    secs.append(time.perf_counter() - t)
                ious, pred = match(labels, truth, [x.ids for x in res.instances])
                matched = int(sum(v >= 0.5 for v in pred))
                rows.append({"scene": d.name, "arm": name, "category": c, "true": len(truth),
                             "returned": len(res.instances), "matched": matched, "ious": ious,
                             "seconds": float(np.median(secs))})
                print(f"  {name:10s} {c:28s} true {len(truth):3d} returned {len(res.instances):3d} "
                      f"(IoU >= 0.5: {matched}) mean {np.mean(ious):.3f} min {np.min(ious):.3f} "
                      f"{np.median(secs):.2f} s", flush=True)
    return rows


def report(rows: list[dict], arms: list[str], cmd: str, seconds: float) -> list[str]:
    lines = [f"## Category queries ({time.strftime('%Y-%m-%d %H:%M')} UTC)", "",
             f"`{cmd}` — {machine()}; load at the end {load()}; {seconds:.0f} s.", "",
             "Mean over the true instances of their best 3D IoU among the answer's instances; in brackets the "
             "true / returned instance counts summed over the categories and the share of the returned ones "
             "that are some true instance at 3D IoU >= 0.5 (the rest: fragments, merges, strays); the slowest "
             "category (median of the repeats, in process).", "",
             "| scene | " + " | ".join(arms) + " |", "|---|" + "---:|" * len(arms)]
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    for sc in scenes:
        cells = []
        for a in arms:
            rs = [r for r in rows if r["scene"] == sc and r["arm"] == a]
            ious = [v for r in rs for v in r["ious"]]
            slow = max(rs, key=lambda r: r["seconds"])
            ret = sum(r["returned"] for r in rs)
            cells.append(f"{np.mean(ious):.3f} ({sum(r['true'] for r in rs)} / {ret}, "
                         f"{sum(r['matched'] for r in rs) / max(ret, 1):.2f}); {slow['seconds']:.2f} s {slow['category']!r}")
        lines.append(f"| {sc} | " + " | ".join(cells) + " |")
    allc = []
    for a in arms:
        ious = [v for r in rows if r["arm"] == a for v in r["ious"]]
        ret = sum(r["returned"] for r in rows if r["arm"] == a)
        allc.append(f"**{np.mean(ious):.3f}** ({len(ious)} true / {ret} returned, "
                    f"{sum(r['matched'] for r in rows if r['arm'] == a) / max(ret, 1):.2f})")
    lines += [f"| all | " + " | ".join(allc) + " |", ""]
    lines += ["Per category (scene, category: arm mean IoU [returned] seconds):", ""]
    for sc in scenes:
        for c in dict.fromkeys(r["category"] for r in rows if r["scene"] == sc):
            rs = {r["arm"]: r for r in rows if r["scene"] == sc and r["category"] == c}
            parts = [f"{a} {np.mean(rs[a]['ious']):.3f} [{rs[a]['returned']}, {rs[a]['matched']} matched] "
                     f"{rs[a]['seconds']:.2f} s" for a in arms]
            lines.append(f"- {sc}, {c} ({rs[arms[0]]['true']} true): " + "; ".join(parts))
    return lines + [""]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=[str(ROOT / "bench/out/city1m")],
                    help="folders with scene.ply, cameras.json, instances.json, labels.npy")
    ap.add_argument("--arm", action="append", default=[], metavar="NAME:SEC.KEY=VALUE,...",
                    help="a configuration to compare (default: base:, the defaults)")
    ap.add_argument("--repeats", type=int, default=1, help="timed runs per category and arm (the median)")
    ap.add_argument("--masks", choices=sorted(MASKS), default="clean",
                    help="the annotations' masks as they are, or degraded as bench/retrieval.py's combo")
    ap.add_argument("--md", help="also prepend the report to this file")
    ap.add_argument("--json", help="write the rows here")
    args = ap.parse_args()
    arms = [arm_config(a) for a in (args.arm or ["base:"])]
    t0 = time.perf_counter()
    rows = []
    for d in args.scenes:
        rows += run_scene(Path(d), arms, args.repeats, args.masks)
    cmd = "python bench/category.py " + " ".join(sys.argv[1:])
    text = "\n".join(report(rows, [a for a, _ in arms], cmd, time.perf_counter() - t0))
    print(text)
    if args.json:
        Path(args.json).write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    if args.md:
        p = Path(args.md)
        old = p.read_text() if p.is_file() else "# Category query benchmarks\n\n"
        head, _, rest = old.partition("\n\n")
        tmp = p.with_suffix(".md.tmp")
        tmp.write_text(head + "\n\n" + text + "\n" + rest)
        tmp.replace(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
