"""Does SAM's predicted IoU tell a bad mask? Per (query, view) of the retrieval regimes: the true mask (the
annotations), the SAM mask prompted with its box (``SamFromMasks``, the "perfect detector, real segmenter"
arm of bench/retrieval.py), SAM's predicted IoU, and the mask's real IoU with the truth.

    python bench/retrieval.py --split tune --masks clean          # makes the regimes' scenes first
    python bench/sam_confidence.py --regimes city-s640 indoor-s320 street-s320 --md bench/results/sam_confidence.md

Reports per regime and class: the mean true IoU, the mean predicted IoU, their Pearson and Spearman
correlations, the true IoU per band of predicted IoU, and the true IoU after cutting the SAM mask to its
prompt box grown by 0, 1, 2 and 4 px (does SAM leak outside the box it was given?). The views are the
regime's query views as ``QuerySession`` renders them, without a run cache (the retrieval arms' caches are
neither read nor written).
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

import retrieval as R  # noqa: E402  (bench/retrieval.py: the regimes, the queries, the SAM model)

from qg_dist.cameras.inria_json import read_cameras_json  # noqa: E402
from qg_dist.config import Config  # noqa: E402
from qg_dist.run.session import QuerySession  # noqa: E402
from qg_dist.scene.labels import read_instances  # noqa: E402
from qg_dist.segment.annotations import AnnotationSegmenter, source_masks  # noqa: E402
from qg_dist.segment.sam_refine import SamFromMasks, mask_box  # noqa: E402
from qg_dist.sources import open_source  # noqa: E402

GROW = (0, 1, 2, 4)
BANDS = ((0.0, 0.8), (0.8, 0.9), (0.9, 0.95), (0.95, 1.01))


def iou(a: np.ndarray, b: np.ndarray) -> float:
    u = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / u) if u else float("nan")


class Recording(SamFromMasks):
    """SamFromMasks that keeps, per non-empty true mask, the SAM mask's score and its IoU with the truth."""

    def __init__(self, base, sam, cls: dict, *, refine: bool = False):
        super().__init__(base, sam)
        self.cls, self.rows = cls, []
        self.refine = refine  # also the mask after one refinement pass (the box again, the first mask's logits)

    def segment(self, views, text):
        truth = self.base.segment(views, text)
        out = super().segment(views, text)
        for v, t, o in zip(views, truth, out):
            m = np.asarray(t.mask, bool)
            if not m.any():
                continue
            ys, xs = np.nonzero(m)
            row = {"text": text, "class": self.cls[text], "view": v.name, "score": float(o.score),
                   "iou": iou(m, o.mask), "px": int(m.sum()), "sam_px": int(np.count_nonzero(o.mask))}
            if self.refine:
                emb = self.sam.embed(v.image)  # an LRU hit: SamFromMasks embedded it
                box = mask_box(m)
                first = self.sam.predict(emb, box=box)
                row["refined"] = iou(m, self.sam.predict(emb, box=box, mask_input=first.low_res).mask)
            for g in GROW:
                box = np.zeros_like(m)
                box[max(0, ys.min() - g):ys.max() + 1 + g, max(0, xs.min() - g):xs.max() + 1 + g] = True
                row[f"clip{g}"] = iou(m, o.mask & box)
            self.rows.append(row)
        return out


def rank(v: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(v, kind="stable"), kind="stable").astype(np.float64)


def corr(a, b) -> tuple[float, float]:
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 3 or a.std() == 0 or b.std() == 0:
        return float("nan"), float("nan")
    return float(np.corrcoef(a, b)[0, 1]), float(np.corrcoef(rank(a), rank(b))[0, 1])


def regime_rows(name: str, data: Path, sam, queries: int, refine: bool = False) -> list[dict]:
    d = data / name
    if not (d / "cameras.json").is_file():
        raise SystemExit(f"{d}: no scene (run bench/retrieval.py --regimes {name} first)")
    source = open_source(d / "scene.ply").labelled(None)
    _, inst = read_instances(d / "instances.json")
    cams = read_cameras_json(d / "cameras.json")
    picked = R.pick_queries(inst, queries)
    seg = Recording(AnnotationSegmenter(inst, render_masks=source_masks(source)), sam, dict(picked), refine=refine)
    # no run cache: the segmenter must run (cached candidates would skip it) and nothing is left behind; the
    # views are rendered again, a small part of SAM's time
    with QuerySession(source, cams, Config(), seg) as s:
        s.candidates([q for q, _ in picked], progress=True)
    for r in seg.rows:
        r["regime"] = name
    return seg.rows


def table(rows: list[dict]) -> list[str]:
    refined = bool(rows) and "refined" in rows[0]
    out = ["| group | masks | true IoU | predicted IoU | Pearson | Spearman | "
           + " | ".join(f"true IoU, predicted in [{a:g}, {min(b, 1):g}{']' if b > 1 else ')'} (n)" for a, b in BANDS)
           + " | " + " | ".join(f"cut to box +{g} px" for g in GROW) + (" | refined once" if refined else "") + " |",
           "|---|---:|---:|---:|---:|---:|" + "---:|" * (len(BANDS) + len(GROW) + bool(refined))]
    groups = defaultdict(list)
    for r in rows:
        groups[r["regime"]].append(r)
    for r in rows:
        groups[f"class {r['class']}"].append(r)
    groups["**all**"] = rows
    for g, rs in groups.items():
        s = np.array([r["score"] for r in rs])
        t = np.array([r["iou"] for r in rs])
        pe, sp = corr(s, t)
        bands = []
        for a, b in BANDS:
            m = (s >= a) & (s < b)
            bands.append(f"{t[m].mean():.3f} ({m.sum()})" if m.any() else "-")
        clips = [f"{np.mean([r[f'clip{k}'] for r in rs]):.3f}" for k in GROW]
        refined = [f"{np.mean([r['refined'] for r in rs]):.3f}"] if "refined" in rs[0] else []
        out.append(f"| {g} | {len(rs)} | {t.mean():.3f} | {s.mean():.3f} | {pe:.2f} | {sp:.2f} | "
                   + " | ".join(bands + clips + refined) + " |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--regimes", nargs="+", choices=sorted(R.REGIMES), default=["city-s640", "indoor-s320"])
    ap.add_argument("--queries", type=int, default=30)
    ap.add_argument("--data", default=str(ROOT / "bench" / "out" / "retrieval"))
    ap.add_argument("--md", help="append the report here")
    ap.add_argument("--refine", action="store_true",
                    help="also the true IoU after one refinement pass (the box again, the first mask's low-res "
                         "logits as mask_input: SAM's own iterative refinement)")
    args = ap.parse_args()
    from qg_dist.segment.sam_onnx import SamOnnx

    sam = SamOnnx(R.sam_model_dir(), cache_size=256)
    t0 = time.perf_counter()
    rows = []
    for name in args.regimes:
        rows += regime_rows(name, Path(args.data), sam, args.queries, args.refine)
        print(f"[{name}] {sum(r['regime'] == name for r in rows)} masks", flush=True)
    split = {R.REGIMES[n].split for n in args.regimes}
    lines = [f"## SAM's predicted IoU against the true mask IoU ({time.strftime('%Y-%m-%d')})", "",
             f"`python bench/sam_confidence.py --regimes {' '.join(args.regimes)}{' --refine' if args.refine else ''}` ({'/'.join(sorted(split))} "
             f"regimes; {time.perf_counter() - t0:.0f} s). One row per group of (query, view) masks: the SAM mask "
             "prompted with the true mask's box.", ""] + table(rows) + [""]
    text = "\n".join(lines)
    print(text)
    if args.md:
        with open(args.md, "a") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
