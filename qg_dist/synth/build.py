"""``qg synth``: labelled synthetic 3DGS scenes, generated block by block with bounded memory.

Pipeline (all decided by (regime, N, seed, SH degree); same inputs -> byte-identical files):

1. layout: patches, instances and their budgets (``layout.finalize``: exactly N Gaussians).
2. cameras: a candidate pool per regime, a greedy pick of K views maximising instance coverage, targeted
   views for any instance seen fewer than 4 times, held-out slots (index % 8 == 0) filled so every instance
   keeps >= 3 query views and gets a held-out view (``synth.visibility``).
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
"""

from __future__ import annotations

import dataclasses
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
from qg_dist.synth.layout import Layout, finalize
from qg_dist.synth.primitives import logit, sample_patch, to_sh
from qg_dist.synth.visibility import Scenery, greedy_select, interleave, visibility_matrix, visibility_report
from qg_dist.util.atomic import atomic_path, atomic_write_text

KINDS = ("city", "indoor")
DEFAULT_SIZE = {"city": (960, 540), "indoor": (800, 600)}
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

    def instances_json(self) -> dict:
        return {"scene": self.scene_name, "instances": [
            {"id": int(i.id), "category": i.category, "text": i.text, "attributes": i.attributes, "count": int(i.count)}
            for i in self.layout.instances]}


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


def _scenery(L: Layout) -> Scenery:
    I = L.instances
    occ = L.occluders
    return Scenery([i.center for i in I], [i.size for i in I], [i.yaw for i in I],
                   [o[0] for o in occ], [o[1] for o in occ], [o[2] for o in occ], [o[3] for o in occ])


def _eye_ok(L: Layout, scn: Scenery):
    lo, hi = L.bounds_min, L.bounds_max
    if L.scene == "indoor":
        def ok(e):
            return bool(np.all(e > lo + [0.15, 0.15, 0.3]) and np.all(e < hi - [0.15, 0.15, 0.1])
                        and not scn.eye_blocked(e))
    else:
        def ok(e):
            return bool(e[2] >= 1.2 and np.all(e[:2] > lo[:2] - 60) and np.all(e[:2] < hi[:2] + 60)
                        and not scn.eye_blocked(e))
    return ok


def _targeted(scn: Scenery, i: int, width: int, height: int, ok, min_dist: float) -> list[Camera]:
    """Close views of instance i from 8 azimuths at 2 elevations, filtered by ``ok``."""
    c = scn.ic[i]
    R = float(np.linalg.norm(scn.ih[i]))
    out = []
    for el in (30.0, 55.0):
        for k in (0, 4, 2, 6, 1, 5, 3, 7):
            az = math.radians(22.5 + 45.0 * k)
            d = max(3.0 * R, min_dist)
            e = math.radians(el)
            eye = c + d * np.array([math.cos(e) * math.cos(az), math.cos(e) * math.sin(az), math.sin(e)])
            if ok(eye):
                out.append(Camera.look_at(f"target_{i}_{len(out)}", eye, c, width=width, height=height,
                                          fov_x_deg=60.0))
    return out


def plan_cameras(L: Layout, pool: list[Camera], k: int, width: int, height: int) -> tuple[list, np.ndarray, dict]:
    """Pick about ``k`` cameras so every instance is clearly visible in >= 3 query views and, where the slots
    allow, in a held-out view (index % 8 == 0).

    1. held-out first: ceil(k / 8) pool views by greedy max coverage (want 1 view per instance);
    2. query views: k - that many, greedy with want = 4;
    3. targeted close views (8 azimuths x 2 elevations around the instance) for instances with < 3 query views;
    4. the held-out slots the extra views opened go to views of instances without a held-out view yet (pool
       first, then targeted); then pool views keep exactly one held-out view per 8. Held-out coverage is
       best effort (``report["without_heldout_view"]``): with 1 view in 8 held out, small objects seen by few
       views cannot all get one without many more cameras.
    Returns (cameras in final order, visibility [C, I], report)."""
    scn = _scenery(L)
    ok = _eye_ok(L, scn)
    pool = [c for c in pool if ok(c.center)]
    vis = visibility_matrix(pool, scn)
    C, I = vis.shape
    min_dist = 0.5 if L.scene == "indoor" else 6.0
    H = greedy_select(vis, -(-k // 8), want=1)
    free = np.ones(C, bool)
    free[H] = False
    Q = greedy_select(vis, max(0, k - len(H)), want=4, allowed=free)
    free[Q] = False
    hcams, hrows = [pool[i] for i in H], [vis[i] for i in H]
    qcams, qrows = [pool[i] for i in Q], [vis[i] for i in Q]
    cache: dict[int, list] = {}

    def targeted(i: int):
        """Unused targeted views that see instance i, as [camera, row] pairs (consumed by the caller)."""
        if i not in cache:
            cand = _targeted(scn, i, width, height, ok, min_dist)
            cv = visibility_matrix(cand, scn) if cand else np.zeros((0, I), bool)
            cache[i] = [[cand[j], cv[j]] for j in np.flatnonzero(cv[:, i])] if cand else []
        return cache[i]

    n_target = 0
    hq = np.sum(qrows, axis=0) if qrows else np.zeros(I, np.int64)
    for i in np.flatnonzero(hq < 3):
        t = targeted(int(i))
        while hq[i] < 3 and t:
            cam, row = t.pop(0)
            qcams.append(cam)
            qrows.append(row)
            hq = hq + row
            n_target += 1
    hh = np.sum(hrows, axis=0) if hrows else np.zeros(I, np.int64)

    def add_held(cam, row):
        nonlocal hh
        hcams.append(cam)
        hrows.append(row)
        hh = hh + row

    def free_slot() -> bool:
        return -(-(len(qcams) + len(hcams)) // 8) > len(hcams)

    # slots opened by the targeted query views go first to pool views covering instances without a
    # held-out view, then to targeted views of such instances
    while free_slot() and free.any() and (hh == 0).any():
        c = greedy_select(vis, 1, want=1, allowed=free, have=hh, fill=False)
        if not c:
            break
        free[c[0]] = False
        add_held(pool[c[0]], vis[c[0]])
    for i in np.flatnonzero(hh == 0):
        if not free_slot():
            break
        if hh[i]:
            continue
        t = targeted(int(i))
        if t:
            add_held(*t.pop(0))
            n_target += 1
    # balance: one held-out view per 8 (ceil)
    while -(-(len(qcams) + len(hcams)) // 8) > len(hcams) and free.any():
        c = greedy_select(vis, 1, want=2, allowed=free, have=hh)[0]
        free[c] = False
        add_held(pool[c], vis[c])
    while -(-(len(qcams) + len(hcams)) // 8) < len(hcams):
        if free.any():
            c = greedy_select(vis, 1, want=6, allowed=free, have=hq)[0]
            free[c] = False
            cam, row = pool[c], vis[c]
        else:
            spare = [(i, v) for i, v in cache.items() if v]
            if not spare:
                break
            cam, row = spare[0][1].pop(0)
            n_target += 1
        qcams.append(cam)
        qrows.append(row)
        hq = hq + row
    cams = qcams + hcams
    V = np.stack(qrows + hrows) if cams else np.zeros((0, I), bool)
    order = interleave(list(range(len(qcams))), list(range(len(qcams), len(cams))))
    final = []
    for pos, j in enumerate(order):
        kind = cams[j].name.rsplit("_", 1)[0].split("_")[0]
        final.append(dataclasses.replace(cams[j], name=f"{pos:04d}_{kind}", id=pos))
    Vf = V[order]
    rep = visibility_report(Vf)
    rep["targeted_views"] = n_target
    rep["pool"] = len(pool)
    return final, Vf, rep


def default_cameras(L: Layout) -> int:
    if L.scene == "indoor":
        return 48
    return 16 + 12 * L.meta["nx"] * L.meta["ny"]


def make_plan(kind: str, n: int, seed: int, *, sh_degree: int = 0, width: int | None = None,
              height: int | None = None, n_cameras: int | None = None) -> SynthPlan:
    """Layout, budgets and cameras of a synthetic scene (no Gaussian generated yet)."""
    check_args(kind, n, seed, sh_degree)
    from qg_dist.synth.city import city_camera_pool, city_layout
    from qg_dist.synth.indoor import indoor_camera_pool, indoor_layout

    w0, h0 = DEFAULT_SIZE[kind]
    width, height = width or w0, height or h0
    if kind == "city":
        L = city_layout(n, seed)
        pool_fn = city_camera_pool
    else:
        L = indoor_layout(n, seed)
        pool_fn = indoor_camera_pool
    work = finalize(L, n)
    k = n_cameras if n_cameras is not None else default_cameras(L)
    if k < 1:
        raise ValueError("need at least one camera")
    cams, V, rep = plan_cameras(L, pool_fn(L, width, height), k, width, height)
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


def write_outputs(plan: SynthPlan, out_dir: str | os.PathLike, *, bucket_bytes: int = DEFAULT_BUCKET_BYTES,
                  progress: bool = False) -> dict:
    """Write scene.ply, labels.npy, then instances.json and cameras.json into ``out_dir``, each atomically.
    Returns timings and sizes."""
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
                if bar is not None:
                    bar.close()
                t1 = time.perf_counter()
                emit(rec[np.argsort(rec["key"], kind="stable")])
                del rec
            else:
                shift = np.uint64(64 - int(math.log2(B)))
                tmpdir = tempfile.mkdtemp(prefix=".synth-buckets-", dir=out)
                try:
                    files = [open(os.path.join(tmpdir, f"b{b:04d}.bin"), "wb") for b in range(B)]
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
                    if bar is not None:
                        bar.close()
                    t1 = time.perf_counter()
                    wbar = _tqdm(progress, total=n, desc="shuffle+write")
                    for b in range(B):
                        p = os.path.join(tmpdir, f"b{b:04d}.bin")
                        rec = np.fromfile(p, dtype=dtype)
                        os.unlink(p)
                        emit(rec[np.argsort(rec["key"], kind="stable")])
                        if wbar is not None:
                            wbar.update(len(rec))
                        del rec
                    if wbar is not None:
                        wbar.close()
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
