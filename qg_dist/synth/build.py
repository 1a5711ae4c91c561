"""``qg synth``: labelled synthetic 3DGS scenes, generated block by block with bounded memory.

Pipeline (all decided by (regime, N, seed, SH degree); same inputs -> byte-identical files):

1. layout: patches, instances and their budgets (``layout.finalize``: exactly N Gaussians).
2. cameras (``camera_plan.plan_cameras``): a candidate pool per regime; held-out views (index % 8 == 0)
   are small perturbations (0.3-1.5 m, a few degrees) of query views, chosen so every instance is clearly
   seen by one of them and by its source query view; query views: those sources, a greedy pick maximising
   coverage and targeted views, so every instance has >= 3 (``synth.visibility``).
3. Gaussians: each patch strip is drawn from its own random stream (keyed by its position in the work
   list) and gets a random 64-bit sort key per Gaussian. The file order is the order of these keys: a
   uniform shuffle with no spatial order left.
4. shuffle with bounded memory: records are scattered to B = 2^b bucket files by the top b bits of their
   key, then each bucket is loaded, sorted by key and streamed to ``PlyWriter`` and labels.npy. Sorting by
   key inside buckets taken in order is a global sort by key, so the output does not depend on B (nor on
   the buffer sizes): B = 1 (everything in memory) gives the same bytes.

Memory: O(bucket_bytes + MAX_STRIP) whatever N is; a bucket holds about bucket_bytes of records (68 bytes
per Gaussian at SH degree 0, 248 at degree 3) and is copied ~3 times while sorted and written. Disk: the
temporary buckets need as much space as the PLY again (deleted as they are consumed).
Time: O(N) generation (vectorised numpy per patch strip) + O(N log(N / B)) sorting.

Regimes (``REGIMES``): each module (``city``, ``indoor``, ``street``) exposes a ``layout.Regime`` as
``REGIME``: its layout, camera pool, default image size and view count.
"""

from __future__ import annotations

import importlib
import json
import math
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qg_dist.cameras.inria_json import write_cameras_json
from qg_dist.cameras.model import Camera
from qg_dist.scene.model import GaussianScene
from qg_dist.scene.ply_write import PlyWriter, inria_property_names
from qg_dist.synth.camera_plan import plan_cameras
from qg_dist.synth.layout import Layout, Regime, finalize
from qg_dist.synth.primitives import logit, sample_patch, to_sh
from qg_dist.synth.visibility import HELDOUT_EVERY
from qg_dist.util.atomic import atomic_path, atomic_write_text

REGIMES = {"city": "qg_dist.synth.city", "indoor": "qg_dist.synth.indoor", "street": "qg_dist.synth.street"}
KINDS = tuple(REGIMES)
DEFAULT_BUCKET_BYTES = 128 << 20
FLUSH = 1 << 18  # Gaussians buffered before they are scattered to bucket files
MAX_BUCKETS = 256
MIN_GAUSSIANS = 1000
MAX_GAUSSIANS = 2**31 - 1


@dataclass
class SynthPlan:
    """Everything about a synthetic scene except its Gaussians (cheap: no Gaussian is generated)."""

    kind: str
    n: int
    seed: int
    sh_degree: int
    layout: Layout
    work: list  # [(patch strip, count)], sum of counts == n
    cameras: list[Camera]
    visibility: np.ndarray  # [C, I] bool, cameras x instances
    report: dict

    @property
    def scene_name(self) -> str:
        return f"synth-{self.kind}-n{self.n}-seed{self.seed}"

    def view_counts(self) -> tuple[np.ndarray, np.ndarray]:
        """Per instance: query views and held-out views (index % 8 == 0) that clearly see it."""
        h = np.arange(self.visibility.shape[0]) % HELDOUT_EVERY == 0
        return self.visibility[~h].sum(axis=0), self.visibility[h].sum(axis=0)

    def instances_json(self) -> dict:
        """attributes gain "views" (query views that clearly see the instance) and "heldout_views"."""
        qv, hv = self.view_counts()
        return {"scene": self.scene_name, "instances": [
            {"id": int(i.id), "category": i.category, "text": i.text,
             "attributes": {**i.attributes, "views": int(qv[n]), "heldout_views": int(hv[n])}, "count": int(i.count)}
            for n, i in enumerate(self.layout.instances)]}


def record_dtype(sh_degree: int) -> np.dtype:
    """Bucket record: the PLY properties in file order, then label and sort key."""
    nf = len(inria_property_names(sh_degree, False))
    return np.dtype([("f", "<f4", (nf,)), ("label", "<i4"), ("key", "<u8")])


def check_args(kind: str, n: int, seed: int, sh_degree: int) -> None:
    if kind not in KINDS:
        raise ValueError(f"unknown scene kind {kind!r}: expected one of {', '.join(KINDS)}")
    if not MIN_GAUSSIANS <= n <= MAX_GAUSSIANS:
        raise ValueError(f"number of Gaussians must be in [{MIN_GAUSSIANS}, {MAX_GAUSSIANS}], got {n}")
    if not 0 <= sh_degree <= 3:
        raise ValueError(f"SH degree must be 0..3, got {sh_degree}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")


def regime(kind: str) -> Regime:
    """The generator of one scene kind (its module is imported on first use)."""
    return importlib.import_module(REGIMES[kind]).REGIME


def make_plan(kind: str, n: int, seed: int, *, sh_degree: int = 0, width: int | None = None,
              height: int | None = None, n_cameras: int | None = None) -> SynthPlan:
    """Layout, budgets and cameras of a synthetic scene (no Gaussian generated yet)."""
    check_args(kind, n, seed, sh_degree)
    reg = regime(kind)
    w0, h0 = reg.size
    width, height = width or w0, height or h0
    L = reg.layout(n, seed)
    work = finalize(L, n)
    k = n_cameras if n_cameras is not None else reg.cameras(L)
    if k < 1:
        raise ValueError("need at least one camera")
    cams, V, rep = plan_cameras(L, reg.camera_pool(L, width, height), k, width, height)
    return SynthPlan(kind, n, seed, sh_degree, L, work, cams, V, rep)


# ---------------------------------------------------------------------------------------------------------
# Gaussians
# ---------------------------------------------------------------------------------------------------------

def _strip_records(plan: SynthPlan, w: int, dtype: np.dtype) -> np.ndarray:
    patch, count = plan.work[w]
    rng = np.random.default_rng(np.random.SeedSequence([plan.seed, 0x5A17, w]))
    s = sample_patch(patch, count, rng)
    sh = to_sh(s["rgb"], s["normal"], s["shine"], plan.sh_degree, rng)
    rec = np.empty(count, dtype)
    f = rec["f"]
    K = sh.shape[1] - 1
    f[:, 0:3] = s["pos"]
    f[:, 3:6] = sh[:, 0, :]
    if K:
        f[:, 6:6 + 3 * K] = sh[:, 1:, :].transpose(0, 2, 1).reshape(count, 3 * K)  # channel-major f_rest
    o = 6 + 3 * K
    f[:, o] = logit(s["alpha"])
    f[:, o + 1:o + 4] = s["log_scale"]
    q = s["quat"] * np.exp(0.12 * rng.standard_normal(count))[:, None]  # trained files are unnormalised
    f[:, o + 4:o + 8] = q
    rec["label"] = patch.label
    rec["key"] = rng.integers(0, np.iinfo(np.uint64).max, size=count, dtype=np.uint64, endpoint=True)
    return rec


def iter_records(plan: SynthPlan, dtype: np.dtype, progress=None):
    """Bucket records of every strip in work order, in chunks of at least FLUSH (except the last)."""
    buf, nbuf = [], 0
    for w in range(len(plan.work)):
        r = _strip_records(plan, w, dtype)
        buf.append(r)
        nbuf += len(r)
        if progress is not None:
            progress.update(len(r))
        if nbuf >= FLUSH:
            yield np.concatenate(buf)
            buf, nbuf = [], 0
    if buf:
        yield np.concatenate(buf)


def records_to_scene(rec: np.ndarray, sh_degree: int) -> GaussianScene:
    f = rec["f"]
    n = len(rec)
    K = (sh_degree + 1) ** 2 - 1
    sh = np.empty((n, K + 1, 3), np.float32)
    sh[:, 0, :] = f[:, 3:6]
    if K:
        sh[:, 1:, :] = f[:, 6:6 + 3 * K].reshape(n, 3, K).transpose(0, 2, 1)
    o = 6 + 3 * K
    return GaussianScene(positions=np.ascontiguousarray(f[:, 0:3]), scales=np.ascontiguousarray(f[:, o + 1:o + 4]),
                         quats=np.ascontiguousarray(f[:, o + 4:o + 8]), opacity=np.ascontiguousarray(f[:, o]), sh=sh)


def generate_scene(plan: SynthPlan) -> tuple[GaussianScene, np.ndarray]:
    """The whole scene in memory (small N): same Gaussians, same order as the files."""
    dtype = record_dtype(plan.sh_degree)
    rec = np.concatenate(list(iter_records(plan, dtype)))
    rec = rec[np.argsort(rec["key"], kind="stable")]
    return records_to_scene(rec, plan.sh_degree), rec["label"].astype(np.int32)


def _tqdm(enabled: bool, **kw):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(unit="G", unit_scale=True, file=sys.stderr, dynamic_ncols=True, **kw)


def n_buckets(n: int, sh_degree: int, bucket_bytes: int) -> int:
    total = n * record_dtype(sh_degree).itemsize
    if total <= bucket_bytes:
        return 1
    b = 1 << max(0, math.ceil(math.log2(total / bucket_bytes)))
    return min(MAX_BUCKETS, b)


def _bucket_path(tmpdir: str, b: int) -> str:
    return os.path.join(tmpdir, f"b{b:04d}.bin")


def scatter_to_buckets(plan: SynthPlan, dtype: np.dtype, B: int, tmpdir: str, bar=None) -> None:
    """Generate every record and append it to bucket file b = top log2(B) bits of its key (stable within
    a bucket: records keep their generation order)."""
    shift = np.uint64(64 - int(math.log2(B)))
    files = [open(_bucket_path(tmpdir, b), "wb") for b in range(B)]
    try:
        for chunk in iter_records(plan, dtype, bar):
            bid = (chunk["key"] >> shift).astype(np.int64)
            order = np.argsort(bid, kind="stable")
            chunk = chunk[order]
            edges = np.searchsorted(bid[order], np.arange(B + 1))
            for b in range(B):
                if edges[b + 1] > edges[b]:
                    chunk[edges[b]:edges[b + 1]].tofile(files[b])
    finally:
        for fh in files:
            fh.close()


def gather_buckets(tmpdir: str, B: int, dtype: np.dtype, emit, bar=None) -> None:
    """Load bucket files in order, each sorted by key, to ``emit``; each file is deleted once loaded."""
    for b in range(B):
        p = _bucket_path(tmpdir, b)
        rec = np.fromfile(p, dtype=dtype)
        os.unlink(p)
        emit(rec[np.argsort(rec["key"], kind="stable")])
        if bar is not None:
            bar.update(len(rec))
        del rec


def _close(bar) -> None:
    if bar is not None:
        bar.close()


def write_outputs(plan: SynthPlan, out_dir: str | os.PathLike, *, bucket_bytes: int = DEFAULT_BUCKET_BYTES,
                  progress: bool = False) -> dict:
    """Write scene.ply, labels.npy, then instances.json and cameras.json into ``out_dir``, each atomically.
    Records sorted by key go to both files (``emit``): all at once when they fit ``bucket_bytes``, else
    through B bucket files (``scatter_to_buckets``, ``gather_buckets``). Returns timings and sizes."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dtype = record_dtype(plan.sh_degree)
    n = plan.n
    B = n_buckets(n, plan.sh_degree, bucket_bytes)
    t0 = time.perf_counter()
    stats = {"buckets": B}
    with atomic_path(out / "labels.npy", suffix=".npy") as ltmp, PlyWriter(out / "scene.ply", n, plan.sh_degree) as w:
        with open(ltmp, "wb") as lf:
            np.lib.format.write_array_header_1_0(lf, {"descr": "<i4", "fortran_order": False, "shape": (n,)})

            def emit(rec):
                w.write(records_to_scene(rec, plan.sh_degree))
                lf.write(rec["label"].astype("<i4").tobytes())

            bar = _tqdm(progress, total=n, desc="generate")
            if B == 1:
                rec = np.concatenate(list(iter_records(plan, dtype, bar)))
                _close(bar)
                t1 = time.perf_counter()
                emit(rec[np.argsort(rec["key"], kind="stable")])
                del rec
            else:
                tmpdir = tempfile.mkdtemp(prefix=".synth-buckets-", dir=out)
                try:
                    scatter_to_buckets(plan, dtype, B, tmpdir, bar)
                    _close(bar)
                    t1 = time.perf_counter()
                    wbar = _tqdm(progress, total=n, desc="shuffle+write")
                    gather_buckets(tmpdir, B, dtype, emit, wbar)
                    _close(wbar)
                finally:
                    shutil.rmtree(tmpdir, ignore_errors=True)
    t2 = time.perf_counter()
    atomic_write_text(out / "instances.json", json.dumps(plan.instances_json(), indent=1))
    write_cameras_json(out / "cameras.json", plan.cameras)
    stats.update(generate_s=t1 - t0, write_s=t2 - t1)
    return stats


def synth_scene(kind: str, n: int, seed: int, out_dir: str | os.PathLike, *, sh_degree: int = 0,
                width: int | None = None, height: int | None = None, n_cameras: int | None = None,
                bucket_bytes: int = DEFAULT_BUCKET_BYTES, progress: bool = False) -> SynthPlan:
    """Make and write a labelled synthetic scene (see the module docstring). Returns its plan, with
    ``plan.report`` holding the visibility figures and timings."""
    t0 = time.perf_counter()
    plan = make_plan(kind, n, seed, sh_degree=sh_degree, width=width, height=height, n_cameras=n_cameras)
    t1 = time.perf_counter()
    stats = write_outputs(plan, out_dir, bucket_bytes=bucket_bytes, progress=progress)
    plan.report.update(stats, plan_s=t1 - t0)
    return plan
