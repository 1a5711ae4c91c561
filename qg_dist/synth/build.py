"""``qg synth``: labelled synthetic 3DGS scenes, generated block by block with bounded memory.

Pipeline (all decided by (regime, N, seed, SH degree); same inputs -> byte-identical files):

1. layout: patches, instances and their budgets (``layout.finalize``: exactly N Gaussians).
2. cameras (``plan_cameras``): a candidate pool per regime; held-out views (index % 8 == 0) are small
   perturbations (~1.5 m, a few degrees) of query views, chosen so every instance is clearly seen by one
   of them and by its source query view; query views: those sources, a greedy pick maximising coverage and
   targeted views, so every instance has >= 3 (``synth.visibility``).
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
import heapq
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
from qg_dist.synth.visibility import HELDOUT_EVERY, Scenery, greedy_select, visibility_matrix, visibility_report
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


# Held-out views are small perturbations of query views, like the interleaved frames of a real capture.
# (right, lift, forward) in units of HELDOUT_STEP metres, yaw (to the right) and pitch (up) in degrees.
# PRIMARY (a step back, tilted up a little) is tried for every candidate source view, the others only for
# instances still without a held-out view; TOWARD steps, then turns at most MAX_TURN_DEG to one instance.
HELDOUT_STEP = {"city": 1.5, "indoor": 0.3}
PRIMARY = (0.0, 0.0, -1.0, 0.0, 2.0)
JITTERS = ((1.0, 0.2, 0.0, -2.0, 1.0), (-1.0, 0.2, 0.0, 2.0, 1.0), (0.0, 0.0, 1.0, 0.0, -2.0),
           (0.6, -0.2, 0.6, 3.0, -1.0), (-0.6, -0.2, 0.6, -3.0, -1.0))
TOWARD = ((0.5, 0.0, 0.8), (-0.5, 0.0, 0.8), (0.0, 0.0, 0.4))
MAX_TURN_DEG = 4.0
LAZY_BATCH = 64  # perturbations evaluated together in the lazy greedy cover


def plan_cameras(L: Layout, pool: list[Camera], k: int, width: int, height: int) -> tuple[list, np.ndarray, dict]:
    """Pick cameras (about ``k``, more where the held-out views need them) so every instance is clearly
    visible in >= 3 query views and in >= 1 held-out view (index % 8 == 0) that is a small perturbation of a
    query view which sees it too: held-out views look like query views, as in a real capture.

    1. held-out views are never plain pool views: each is a view moved by about HELDOUT_STEP (1.5 m in the
       city, 0.3 m indoors) and turned a few degrees (``PRIMARY``, ``JITTERS``, ``TOWARD``). It *serves*
       instance i when both it and its source view see i. Set cover of the instances by served sets: lazy
       greedy over the ``PRIMARY`` perturbations of all pool views (a source's own visibility row bounds
       what its perturbation serves, so few are evaluated), then greedy over every perturbation of the pool
       views that see an instance still unserved, then reverse delete of redundant ones. Sources become
       query views;
    2. query views: the sources, pool views by greedy max coverage (want = 4) up to k - ceil(k / 8),
       targeted close views (8 azimuths x 2 elevations around the instance) for instances with < 3 query
       views; an instance no pool perturbation serves gets a targeted query view and a perturbation of it;
    3. slots: H held-out views need ceil(Q / 7) <= H <= Q // 7 + 1 for Q query views: more pool views become
       query views while H is too large (greedy want = 6), perturbations of query views fill held-out slots
       while H is too small (greedy on served sets, want = 2);
    4. order: held-out view m at index 8m, right after it its source query view (unless already placed),
       then the next query views in selection order.
    An instance no camera can see clearly at all (say an 8 cm apple in 160-px-wide views) stays without
    views: ``report["without_heldout_view"]`` / ``["below_3_views"]`` count those.
    With 1 view in 8 held out, C >= 8 (H - 1) + 1 cameras for a cover of size H: in the city the cover, not
    ``k``, sets the camera count (about 8 per held-out view).
    Returns (cameras in final order, visibility [C, I], report)."""
    from qg_dist.cameras.generate import jitter_camera

    scn = _scenery(L)
    ok = _eye_ok(L, scn)
    pool = [c for c in pool if ok(c.center)]
    vis = visibility_matrix(pool, scn)
    C, I = vis.shape
    min_dist = 0.5 if L.scene == "indoor" else 6.0
    step = HELDOUT_STEP.get(L.scene, 1.0)

    def jitter(src: Camera, key) -> Camera | None:
        kind, p, inst = key
        if kind == "t":
            r, u, f = TOWARD[p]
            cam = jitter_camera(src, right=r * step, lift=u * step, forward=f * step, toward=scn.ic[inst],
                                max_turn_deg=MAX_TURN_DEG, name="heldout")
        else:
            r, u, f, yaw, pitch = PRIMARY if kind == "p" else JITTERS[p]
            cam = jitter_camera(src, right=r * step, lift=u * step, forward=f * step, yaw_deg=yaw,
                                pitch_deg=pitch, name="heldout")
        return cam if ok(cam.center) else None

    def evaluate(specs):
        """specs: [(source camera, source visibility row, key)] -> (perturbed cameras, None where outside
        the scene; served rows [len(specs), I] bool)."""
        cams = [jitter(cam, key) for cam, _, key in specs]
        good = [n for n, c in enumerate(cams) if c is not None]
        srv = np.zeros((len(specs), I), bool)
        if good:
            srv[good] = visibility_matrix([cams[n] for n in good], scn) & np.stack([specs[n][1] for n in good])
        return cams, srv

    PKEY = ("p", 0, 0)
    held: list[list] = []  # [camera, source tag ("pool", c) / ("query", j), key, served row]
    served = np.zeros(I, np.int64)  # held-out views serving each instance

    def add_held(cam, tag, key, srow):
        nonlocal served
        held.append([cam, tag, key, srow])
        served = served + srow

    # 1. held-out cover by perturbations of pool views
    heap = [(-int(n), c) for c, n in enumerate(vis.sum(axis=1)) if n]
    heapq.heapify(heap)
    evaluated: dict[int, tuple] = {}
    while heap and (served == 0).any():
        neg, c = heapq.heappop(heap)
        if c not in evaluated:  # refresh its bound; evaluate it and the next unevaluated ones together
            bound = int(np.count_nonzero(vis[c] & (served == 0)))
            if bound < -neg:
                if bound:
                    heapq.heappush(heap, (-bound, c))
                continue
            batch, back = [c], []
            while heap and len(batch) < LAZY_BATCH:
                e = heapq.heappop(heap)
                (back if e[1] in evaluated else batch).append(e if e[1] in evaluated else e[1])
            for e in back:
                heapq.heappush(heap, e)
            cams, srv = evaluate([(pool[b], vis[b], PKEY) for b in batch])
            for n, b in enumerate(batch):
                evaluated[b] = (cams[n], srv[n])
                if n:
                    g = int(np.count_nonzero(srv[n] & (served == 0))) if cams[n] is not None else 0
                    if g:
                        heapq.heappush(heap, (-g, b))
        cam, srow = evaluated[c]
        gain = int(np.count_nonzero(srow & (served == 0))) if cam is not None else 0
        if gain == 0:
            continue
        if heap and gain < -heap[0][0]:
            heapq.heappush(heap, (-gain, c))
            continue
        add_held(cam, ("pool", c), PKEY, srow)
    n_eval = len(evaluated)
    del evaluated, heap
    missing = np.flatnonzero(served == 0)
    if len(missing):
        specs = {}
        for i in missing:
            for c in np.flatnonzero(vis[:, i]):
                for p in range(len(TOWARD)):
                    specs[(int(c), ("t", p, int(i)))] = None
                for p in range(len(JITTERS)):
                    specs[(int(c), ("j", p, 0))] = None
        specs = list(specs)
        cams, srv = evaluate([(pool[c], vis[c], key) for c, key in specs])
        for n in greedy_select(srv, len(specs), want=1, have=served, fill=False):
            add_held(cams[n], ("pool", specs[n][0]), specs[n][1], srv[n])
    for n in range(len(held) - 1, -1, -1):  # reverse delete: all it serves is served by others too
        if not (served[held[n][3]] < 2).any():
            served = served - held[n][3]
            del held[n]
    # 2. query views: the sources, then greedy from the pool, then targeted views
    free = np.ones(C, bool)
    Q: list[int] = []
    for h in held:
        if free[h[1][1]]:
            free[h[1][1]] = False
            Q.append(h[1][1])
    have = vis[Q].sum(axis=0) if Q else np.zeros(I, np.int64)
    Q += greedy_select(vis, max(0, k - -(-k // 8) - len(Q)), want=4, allowed=free, have=have)
    free[Q] = False
    qidx = {c: j for j, c in enumerate(Q)}
    for h in held:
        h[1] = ("query", qidx[h[1][1]])
    qcams, qrows = [pool[c] for c in Q], [vis[c] for c in Q]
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

    def add_query(cam, row, is_targeted: bool):
        nonlocal hq, n_target
        qcams.append(cam)
        qrows.append(row)
        hq = hq + row
        n_target += int(is_targeted)

    for i in np.flatnonzero(hq < 3):
        t = targeted(int(i))
        while hq[i] < 3 and t:
            add_query(*t.pop(0), True)
    keys = [("t", p, 0) for p in range(len(TOWARD))] + [PKEY] + [("j", p, 0) for p in range(len(JITTERS))]
    for i in np.flatnonzero(served == 0):  # last resort: a targeted query view and a perturbation of it
        if served[i]:
            continue
        t = targeted(int(i))
        for n, (cam, row) in enumerate(t):
            ks = [(kk[0], kk[1], int(i)) if kk[0] == "t" else kk for kk in keys]
            cams, srv = evaluate([(cam, row, kk) for kk in ks])
            hit = np.flatnonzero(srv[:, i])
            if len(hit):
                add_query(cam, row, True)
                add_held(cams[hit[0]], ("query", len(qcams) - 1), ks[hit[0]], srv[hit[0]])
                del t[n]
                break
    # 3. slots: ceil(Q / 7) <= H <= Q // 7 + 1
    grow = 7 * (len(held) - 1) - len(qcams)
    if grow > 0:
        add = greedy_select(vis, grow, want=6, allowed=free, have=hq)
        free[add] = False
        for c in add:
            add_query(pool[c], vis[c], False)
        for cam, row in [t for v in cache.values() for t in v][:max(0, grow - len(add))]:
            add_query(cam, row, True)
    used = {(h[1][1], h[2]) for h in held}
    for key in [PKEY] + [("j", p, 0) for p in range(len(JITTERS))]:
        need = -(-len(qcams) // 7) - len(held)
        if need <= 0:
            break
        js = [j for j in range(len(qcams)) if (j, key) not in used]
        cams, srv = evaluate([(qcams[j], qrows[j], key) for j in js])
        allowed = np.array([c is not None for c in cams], bool)
        for n in greedy_select(srv, need, want=2, allowed=allowed, have=served):
            add_held(cams[n], ("query", js[n]), key, srv[n])
    # 4. order: held-out view m at 8m, its source query view next, then query views in selection order
    held.sort(key=lambda h: h[1][1])
    src_of = [h[1][1] for h in held]
    sources = set(src_of)
    placed = np.zeros(len(qcams), bool)
    plain = [j for j in range(len(qcams)) if j not in sources]
    order: list[tuple[str, int]] = []
    pi = si = n_placed = 0
    for m, j in enumerate(src_of):
        order.append(("h", m))
        block = []
        if not placed[j]:
            placed[j] = True
            block.append(j)
        while len(block) < 7 and n_placed + len(block) < len(qcams):
            while pi < len(plain) and placed[plain[pi]]:
                pi += 1
            if pi < len(plain):
                nxt = plain[pi]
            else:
                while placed[src_of[si]]:
                    si += 1
                nxt = src_of[si]
            placed[nxt] = True
            block.append(nxt)
        n_placed += len(block)
        order += [("q", j) for j in block]
    order += [("q", int(j)) for j in np.flatnonzero(~placed)]  # only when the slots could not be balanced
    final, rows, offs, turns = [], [], [], []
    hv = visibility_matrix([h[0] for h in held], scn) if held else np.zeros((0, I), bool)
    for pos, (kind, j) in enumerate(order):
        if kind == "h":
            cam, row, src = held[j][0], hv[j], qcams[held[j][1][1]]
            name = "heldout"
            offs.append(float(np.linalg.norm(cam.center - src.center)))
            cosang = float(np.asarray(cam.R)[2] @ np.asarray(src.R)[2])
            turns.append(math.degrees(math.acos(max(-1.0, min(1.0, cosang)))))
        else:
            cam, row = qcams[j], qrows[j]
            name = cam.name.rsplit("_", 1)[0].split("_")[0]
        final.append(dataclasses.replace(cam, name=f"{pos:04d}_{name}", id=pos))
        rows.append(row)
    Vf = np.stack(rows) if rows else np.zeros((0, I), bool)
    rep = visibility_report(Vf)
    hpos = np.arange(len(final)) % HELDOUT_EVERY == 0
    rep.update(targeted_views=n_target, pool=len(pool), heldout_cameras=len(held), perturbations_evaluated=n_eval,
               heldout_aligned=bool(len(order) == len(final)
                                    and all((kd == "h") == h for (kd, _), h in zip(order, hpos))),
               without_close_heldout=int(np.count_nonzero(served == 0)),
               heldout_max_offset_m=round(max(offs), 3) if offs else 0.0,
               heldout_max_turn_deg=round(max(turns), 2) if turns else 0.0)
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
