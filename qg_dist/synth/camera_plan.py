"""Which cameras a synthetic scene ships with, and in which order (``plan_cameras``).

Contract: every instance is clearly visible (``synth.visibility``) in >= 3 query views and in >= 1 held-out
view (index % 8 == 0) that is a small perturbation of a query view which sees it too, so held-out views look
like query views, as the interleaved frames of a real capture do.

1. held-out cover (``cover_with_primary``, ``cover_missing``, ``HeldOut.drop_redundant``): held-out views are
   never plain pool views: each is a view moved by about ``SceneRules.heldout_step`` (1.5 m in the city,
   0.3 m indoors, 1 m in the street) and turned a few degrees (``PRIMARY``, ``JITTERS``, ``TOWARD``). It
   *serves* instance i when both it and its source view see i. Set cover of the instances by served sets:
   lazy greedy over the ``PRIMARY`` perturbations of all pool views (a source's own visibility row bounds
   what its perturbation serves, so few are evaluated), then greedy over every perturbation of the pool
   views that see an instance still unserved, then reverse delete of redundant ones. Sources become query
   views;
2. query views (``pick_query_views``, ``add_targeted_queries``, ``rescue_unserved``): the sources, pool views
   by greedy max coverage (want = 4) up to k - ceil(k / 8), targeted close views (8 azimuths x 2 elevations
   around the instance) for instances with < 3 query views; an instance no pool perturbation serves gets a
   targeted query view and a perturbation of it;
3. slots (``balance_slots``): H held-out views need ceil(Q / 7) <= H <= Q // 7 + 1 for Q query views: more
   pool views become query views while H is too large (greedy want = 6), perturbations of query views fill
   held-out slots while H is too small (greedy on served sets, want = 2);
4. order (``interleave_order``): held-out view m at index 8m, right after it its source query view (unless
   already placed), then the next query views in selection order.

An instance no camera can see clearly at all (say an 8 cm apple in 160-px-wide views) stays without views:
``report["without_heldout_view"]`` / ``["below_3_views"]`` count those. With 1 view in 8 held out,
C >= 8 (H - 1) + 1 cameras for a cover of size H: in the city the cover, not ``k``, sets the camera count
(about 8 per held-out view).

Cost: dominated by ``visibility_matrix`` calls, O(pool x instances) once plus O(perturbations evaluated x
instances); the lazy greedy evaluates perturbations in batches of ``LAZY_BATCH``.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from qg_dist.cameras.generate import jitter_camera
from qg_dist.cameras.model import Camera
from qg_dist.synth.layout import Layout
from qg_dist.synth.visibility import HELDOUT_EVERY, Scenery, greedy_select, visibility_matrix, visibility_report


@dataclass(frozen=True)
class SceneRules:
    """What the camera planner needs to know about a regime."""

    heldout_step: float  # metres: the unit of the PRIMARY / JITTERS / TOWARD moves of a held-out view
    target_min_dist: float  # metres: the closest a targeted view comes to the instance's centre
    indoor: bool  # eyes stay inside the room's walls (else: above the ground, near the scene)


RULES = {
    "city": SceneRules(heldout_step=1.5, target_min_dist=6.0, indoor=False),
    "indoor": SceneRules(heldout_step=0.3, target_min_dist=0.5, indoor=True),
    "street": SceneRules(heldout_step=1.0, target_min_dist=4.0, indoor=False),
}

# Perturbations: (right, lift, forward) in units of heldout_step, yaw (to the right) and pitch (up) in
# degrees. PRIMARY (a step back, tilted up a little) is tried for every candidate source view, the others
# only for instances still without a held-out view; TOWARD steps, then turns at most MAX_TURN_DEG to one
# instance. A perturbation key is (kind, index, instance): ("p", 0, 0), ("j", index into JITTERS, 0) or
# ("t", index into TOWARD, the instance turned to).
PRIMARY = (0.0, 0.0, -1.0, 0.0, 2.0)
JITTERS = ((1.0, 0.2, 0.0, -2.0, 1.0), (-1.0, 0.2, 0.0, 2.0, 1.0), (0.0, 0.0, 1.0, 0.0, -2.0),
           (0.6, -0.2, 0.6, 3.0, -1.0), (-0.6, -0.2, 0.6, -3.0, -1.0))
TOWARD = ((0.5, 0.0, 0.8), (-0.5, 0.0, 0.8), (0.0, 0.0, 0.4))
MAX_TURN_DEG = 4.0
LAZY_BATCH = 64  # perturbations evaluated together in the lazy greedy cover
PKEY = ("p", 0, 0)
JITTER_KEYS = [("j", p, 0) for p in range(len(JITTERS))]


# ---------------------------------------------------------------------------------------------------------
# the scene as the planner sees it
# ---------------------------------------------------------------------------------------------------------

def scenery(L: Layout) -> Scenery:
    """Instance and occluder boxes of a layout, as arrays for ``visibility_matrix``."""
    I = L.instances
    occ = L.occluders
    return Scenery([i.center for i in I], [i.size for i in I], [i.yaw for i in I],
                   [o[0] for o in occ], [o[1] for o in occ], [o[2] for o in occ], [o[3] for o in occ])


def eye_rule(L: Layout, scn: Scenery, rules: SceneRules) -> Callable[[np.ndarray], bool]:
    """Where a camera centre may be: indoors 15 cm inside the walls (30 cm above the floor, 10 cm below the
    ceiling); outdoors at least 1.2 m above the ground and within 60 m of the scene's footprint; never
    inside (or within 0.3 m of) an occluder box."""
    lo, hi = L.bounds_min, L.bounds_max
    if rules.indoor:
        def ok(e):
            return bool(np.all(e > lo + [0.15, 0.15, 0.3]) and np.all(e < hi - [0.15, 0.15, 0.1])
                        and not scn.eye_blocked(e))
    else:
        def ok(e):
            return bool(e[2] >= 1.2 and np.all(e[:2] > lo[:2] - 60) and np.all(e[:2] < hi[:2] + 60)
                        and not scn.eye_blocked(e))
    return ok


@dataclass
class PlanContext:
    """What every planning step reads: the scene's boxes, the eye rule, the regime's distances, image size."""

    scn: Scenery
    ok: Callable[[np.ndarray], bool]
    rules: SceneRules
    width: int
    height: int

    @property
    def n_inst(self) -> int:
        return self.scn.ic.shape[0]


def perturb(ctx: PlanContext, src: Camera, key: tuple) -> Camera | None:
    """The held-out candidate ``key`` (see ``PRIMARY``) made from ``src``; None where its eye breaks the
    eye rule."""
    kind, p, inst = key
    step = ctx.rules.heldout_step
    if kind == "t":
        r, u, f = TOWARD[p]
        cam = jitter_camera(src, right=r * step, lift=u * step, forward=f * step, toward=ctx.scn.ic[inst],
                            max_turn_deg=MAX_TURN_DEG, name="heldout")
    else:
        r, u, f, yaw, pitch = PRIMARY if kind == "p" else JITTERS[p]
        cam = jitter_camera(src, right=r * step, lift=u * step, forward=f * step, yaw_deg=yaw,
                            pitch_deg=pitch, name="heldout")
    return cam if ctx.ok(cam.center) else None


def evaluate(ctx: PlanContext, specs: list) -> tuple[list, np.ndarray]:
    """specs: [(source camera, source visibility row [I], key)] -> (perturbed cameras, None where outside
    the eye rule; served rows [len(specs), I] bool: seen by both the perturbation and its source)."""
    cams = [perturb(ctx, cam, key) for cam, _, key in specs]
    good = [n for n, c in enumerate(cams) if c is not None]
    srv = np.zeros((len(specs), ctx.n_inst), bool)
    if good:
        srv[good] = visibility_matrix([cams[n] for n in good], ctx.scn) & np.stack([specs[n][1] for n in good])
    return cams, srv


def targeted_views(ctx: PlanContext, i: int) -> list[Camera]:
    """Close views of instance i from 8 azimuths at 2 elevations (30 and 55 degrees), at 3 times its
    half-diagonal but at least ``target_min_dist``, those the eye rule allows."""
    scn = ctx.scn
    c = scn.ic[i]
    R = float(np.linalg.norm(scn.ih[i]))
    out = []
    for el in (30.0, 55.0):
        for k in (0, 4, 2, 6, 1, 5, 3, 7):
            az = math.radians(22.5 + 45.0 * k)
            d = max(3.0 * R, ctx.rules.target_min_dist)
            e = math.radians(el)
            eye = c + d * np.array([math.cos(e) * math.cos(az), math.cos(e) * math.sin(az), math.sin(e)])
            if ctx.ok(eye):
                out.append(Camera.look_at(f"target_{i}_{len(out)}", eye, c, width=ctx.width, height=ctx.height,
                                          fov_x_deg=60.0))
    return out


class TargetedPool:
    """Targeted views per instance, made on first request; each list holds [camera, visibility row] pairs
    of the views that see the instance, and callers consume them (pop / del)."""

    def __init__(self, ctx: PlanContext):
        self.ctx = ctx
        self.cache: dict[int, list] = {}

    def unused(self, i: int) -> list:
        if i not in self.cache:
            cand = targeted_views(self.ctx, i)
            cv = visibility_matrix(cand, self.ctx.scn) if cand else np.zeros((0, self.ctx.n_inst), bool)
            self.cache[i] = [[cand[j], cv[j]] for j in np.flatnonzero(cv[:, i])] if cand else []
        return self.cache[i]

    def all_unused(self) -> list:
        """Every unused targeted view made so far, in the order the instances were first asked for."""
        return [t for v in self.cache.values() for t in v]


# ---------------------------------------------------------------------------------------------------------
# held-out and query views under construction
# ---------------------------------------------------------------------------------------------------------

@dataclass
class HeldView:
    cam: Camera
    source: int  # its source view: a pool index until ``pick_query_views``, then a query index
    key: tuple  # the perturbation that made it from the source
    served: np.ndarray  # [I] bool: instances it and its source both see


class HeldOut:
    """The held-out views chosen so far and, per instance, how many serve it."""

    def __init__(self, n_inst: int):
        self.views: list[HeldView] = []
        self.served = np.zeros(n_inst, np.int64)

    def __len__(self) -> int:
        return len(self.views)

    def add(self, cam: Camera, source: int, key: tuple, served: np.ndarray) -> None:
        self.views.append(HeldView(cam, source, key, served))
        self.served = self.served + served

    def unserved(self) -> np.ndarray:
        """[I] bool: instances no held-out view serves yet."""
        return self.served == 0

    def drop_redundant(self) -> None:
        """Reverse delete: drop, last first, every view whose instances all have another serving view."""
        for n in range(len(self.views) - 1, -1, -1):
            row = self.views[n].served
            if not (self.served[row] < 2).any():
                self.served = self.served - row
                del self.views[n]


class QueryViews:
    """The query views chosen so far, their visibility rows and per-instance view counts."""

    def __init__(self, cams: list[Camera], rows: list[np.ndarray], n_inst: int):
        self.cams, self.rows = cams, rows
        self.have = np.sum(rows, axis=0) if rows else np.zeros(n_inst, np.int64)
        self.n_targeted = 0

    def __len__(self) -> int:
        return len(self.cams)

    def add(self, cam: Camera, row: np.ndarray, targeted: bool) -> None:
        self.cams.append(cam)
        self.rows.append(row)
        self.have = self.have + row
        self.n_targeted += int(targeted)


# ---------------------------------------------------------------------------------------------------------
# 1. held-out cover by perturbations of pool views
# ---------------------------------------------------------------------------------------------------------

def _pop_batch(heap: list, first: int, evaluated: dict) -> list[int]:
    """``first`` and up to LAZY_BATCH - 1 more unevaluated cameras popped off the heap (evaluated ones met on
    the way go back)."""
    batch, back = [first], []
    while heap and len(batch) < LAZY_BATCH:
        e = heapq.heappop(heap)
        if e[1] in evaluated:
            back.append(e)
        else:
            batch.append(e[1])
    for e in back:
        heapq.heappush(heap, e)
    return batch


def cover_with_primary(ctx: PlanContext, pool: list[Camera], vis: np.ndarray, held: HeldOut) -> int:
    """Lazy greedy set cover of the instances by the ``PRIMARY`` perturbations of pool views (gain: the
    unserved instances it serves). An unevaluated view's bound is its own visibility row; when it reaches
    the top it is evaluated together with the next unevaluated views (``LAZY_BATCH``), whose exact gains go
    back on the heap. Returns the number of perturbations evaluated."""
    heap = [(-int(n), c) for c, n in enumerate(vis.sum(axis=1)) if n]
    heapq.heapify(heap)
    evaluated: dict[int, tuple] = {}
    while heap and held.unserved().any():
        neg, c = heapq.heappop(heap)
        if c not in evaluated:  # refresh its bound; evaluate it and the next unevaluated ones together
            bound = int(np.count_nonzero(vis[c] & held.unserved()))
            if bound < -neg:
                if bound:
                    heapq.heappush(heap, (-bound, c))
                continue
            batch = _pop_batch(heap, c, evaluated)
            cams, srv = evaluate(ctx, [(pool[b], vis[b], PKEY) for b in batch])
            for n, b in enumerate(batch):
                evaluated[b] = (cams[n], srv[n])
                if n:
                    g = int(np.count_nonzero(srv[n] & held.unserved())) if cams[n] is not None else 0
                    if g:
                        heapq.heappush(heap, (-g, b))
        cam, srow = evaluated[c]
        gain = int(np.count_nonzero(srow & held.unserved())) if cam is not None else 0
        if gain == 0:
            continue
        if heap and gain < -heap[0][0]:
            heapq.heappush(heap, (-gain, c))
            continue
        held.add(cam, c, PKEY, srow)
    return len(evaluated)


def cover_missing(ctx: PlanContext, pool: list[Camera], vis: np.ndarray, held: HeldOut) -> None:
    """For instances still unserved: every ``TOWARD`` (turned to that instance) and ``JITTERS``
    perturbation of every pool view that sees one, then greedy cover over them."""
    missing = np.flatnonzero(held.unserved())
    if not len(missing):
        return
    specs: dict = {}  # ordered set of (pool index, key)
    for i in missing:
        for c in np.flatnonzero(vis[:, i]):
            for p in range(len(TOWARD)):
                specs[(int(c), ("t", p, int(i)))] = None
            for key in JITTER_KEYS:
                specs[(int(c), key)] = None
    specs = list(specs)
    cams, srv = evaluate(ctx, [(pool[c], vis[c], key) for c, key in specs])
    for n in greedy_select(srv, len(specs), want=1, have=held.served, fill=False):
        held.add(cams[n], specs[n][0], specs[n][1], srv[n])


# ---------------------------------------------------------------------------------------------------------
# 2. query views
# ---------------------------------------------------------------------------------------------------------

def pick_query_views(pool: list[Camera], vis: np.ndarray, held: HeldOut, k: int
                     ) -> tuple[QueryViews, np.ndarray]:
    """The held-out views' sources, then pool views by greedy max coverage (want = 4) up to
    k - ceil(k / 8) query views. Held-out sources become query indices. Returns (query views, [C] bool
    pool views still free)."""
    C, I = vis.shape
    free = np.ones(C, bool)
    Q: list[int] = []
    for h in held.views:
        if free[h.source]:
            free[h.source] = False
            Q.append(h.source)
    have = vis[Q].sum(axis=0) if Q else np.zeros(I, np.int64)
    Q += greedy_select(vis, max(0, k - -(-k // 8) - len(Q)), want=4, allowed=free, have=have)
    free[Q] = False
    qidx = {c: j for j, c in enumerate(Q)}
    for h in held.views:
        h.source = qidx[h.source]
    return QueryViews([pool[c] for c in Q], [vis[c] for c in Q], I), free


def add_targeted_queries(queries: QueryViews, targets: TargetedPool) -> None:
    """Targeted views as query views until every instance that had < 3 query views has 3 (or its targeted
    views run out)."""
    for i in np.flatnonzero(queries.have < 3):
        t = targets.unused(int(i))  # asked for even when earlier additions already gave i its 3 views
        while queries.have[i] < 3 and t:
            queries.add(*t.pop(0), True)


def rescue_unserved(ctx: PlanContext, queries: QueryViews, held: HeldOut, targets: TargetedPool) -> None:
    """Last resort for an instance no held-out view serves: the first of its targeted views with a
    perturbation that serves it becomes a query view, and that perturbation a held-out view."""
    keys = [("t", p, 0) for p in range(len(TOWARD))] + [PKEY] + JITTER_KEYS
    for i in np.flatnonzero(held.unserved()):
        if held.served[i]:  # served meanwhile by the held-out view of an earlier instance
            continue
        ks = [(kk[0], kk[1], int(i)) if kk[0] == "t" else kk for kk in keys]
        t = targets.unused(int(i))
        for n, (cam, row) in enumerate(t):
            cams, srv = evaluate(ctx, [(cam, row, kk) for kk in ks])
            hit = np.flatnonzero(srv[:, i])
            if len(hit):
                queries.add(cam, row, True)
                held.add(cams[hit[0]], len(queries) - 1, ks[hit[0]], srv[hit[0]])
                del t[n]
                break


# ---------------------------------------------------------------------------------------------------------
# 3. slots, 4. order
# ---------------------------------------------------------------------------------------------------------

def balance_slots(ctx: PlanContext, pool: list[Camera], vis: np.ndarray, free: np.ndarray, queries: QueryViews,
                  held: HeldOut, targets: TargetedPool) -> None:
    """Make ceil(Q / 7) <= H <= Q // 7 + 1 hold for Q query and H held-out views: too many held-out views ->
    more query views (pool views by greedy want = 6, then unused targeted views); too few -> perturbations
    of query views (``PRIMARY`` first, then each of ``JITTERS``) by greedy on served sets (want = 2)."""
    grow = 7 * (len(held) - 1) - len(queries)
    if grow > 0:
        add = greedy_select(vis, grow, want=6, allowed=free, have=queries.have)
        free[add] = False
        for c in add:
            queries.add(pool[c], vis[c], False)
        for cam, row in targets.all_unused()[:max(0, grow - len(add))]:
            queries.add(cam, row, True)
    used = {(h.source, h.key) for h in held.views}
    for key in [PKEY] + JITTER_KEYS:
        need = -(-len(queries) // 7) - len(held)
        if need <= 0:
            break
        js = [j for j in range(len(queries)) if (j, key) not in used]
        cams, srv = evaluate(ctx, [(queries.cams[j], queries.rows[j], key) for j in js])
        allowed = np.array([c is not None for c in cams], bool)
        for n in greedy_select(srv, need, want=2, allowed=allowed, have=held.served):
            held.add(cams[n], js[n], key, srv[n])


def interleave_order(sources: list[int], n_query: int) -> list[tuple[str, int]]:
    """Final order as ("h", held-out index) / ("q", query index) pairs. ``sources``: each held-out view's
    source query index, sorted. Held-out view m goes to position 8m, its source right after it (unless
    placed already), then query views not yet placed, plain ones (no held-out view of their own) first in
    selection order, sources of later held-out views once the plain ones run out; query views left over
    (only when the slots could not be balanced) go last."""
    src_set = set(sources)
    placed = np.zeros(n_query, bool)
    plain = [j for j in range(n_query) if j not in src_set]
    order: list[tuple[str, int]] = []
    pi = si = n_placed = 0
    for m, j in enumerate(sources):
        order.append(("h", m))
        block = []
        if not placed[j]:
            placed[j] = True
            block.append(j)
        while len(block) < HELDOUT_EVERY - 1 and n_placed + len(block) < n_query:
            while pi < len(plain) and placed[plain[pi]]:
                pi += 1
            if pi < len(plain):
                nxt = plain[pi]
            else:
                while placed[sources[si]]:
                    si += 1
                nxt = sources[si]
            placed[nxt] = True
            block.append(nxt)
        n_placed += len(block)
        order += [("q", j) for j in block]
    order += [("q", int(j)) for j in np.flatnonzero(~placed)]
    return order


def assemble(ctx: PlanContext, order: list, held: HeldOut, queries: QueryViews, n_pool: int, n_eval: int
             ) -> tuple[list, np.ndarray, dict]:
    """Cameras in ``order``, renamed ``{position:04d}_{kind}`` with id = position, their visibility rows
    [C, I] and the report (``visibility_report``, the pool size, perturbations evaluated, held-out offsets
    and turns to their sources)."""
    I = ctx.n_inst
    final, rows, offs, turns = [], [], [], []
    hv = visibility_matrix([h.cam for h in held.views], ctx.scn) if len(held) else np.zeros((0, I), bool)
    for pos, (kind, j) in enumerate(order):
        if kind == "h":
            h = held.views[j]
            cam, row, src = h.cam, hv[j], queries.cams[h.source]
            name = "heldout"
            offs.append(float(np.linalg.norm(cam.center - src.center)))
            cosang = float(np.asarray(cam.R)[2] @ np.asarray(src.R)[2])
            turns.append(math.degrees(math.acos(max(-1.0, min(1.0, cosang)))))
        else:
            cam, row = queries.cams[j], queries.rows[j]
            name = cam.name.rsplit("_", 1)[0].split("_")[0]
        final.append(dataclasses.replace(cam, name=f"{pos:04d}_{name}", id=pos))
        rows.append(row)
    Vf = np.stack(rows) if rows else np.zeros((0, I), bool)
    rep = visibility_report(Vf)
    hpos = np.arange(len(final)) % HELDOUT_EVERY == 0
    rep.update(targeted_views=queries.n_targeted, pool=n_pool, heldout_cameras=len(held),
               perturbations_evaluated=n_eval,
               heldout_aligned=bool(len(order) == len(final)
                                    and all((kd == "h") == h for (kd, _), h in zip(order, hpos))),
               without_close_heldout=int(np.count_nonzero(held.unserved())),
               heldout_max_offset_m=round(max(offs), 3) if offs else 0.0,
               heldout_max_turn_deg=round(max(turns), 2) if turns else 0.0)
    return final, Vf, rep


def plan_cameras(L: Layout, pool: list[Camera], k: int, width: int, height: int) -> tuple[list, np.ndarray, dict]:
    """Pick cameras (about ``k``, more where the held-out views need them) from ``pool`` (plus targeted
    views) so that every instance is clearly visible in >= 3 query views and in >= 1 held-out view that is a
    small perturbation of a query view which sees it too (see the module docstring for the steps).
    Returns (cameras in final order, visibility [C, I], report)."""
    scn = scenery(L)
    rules = RULES[L.scene]
    ctx = PlanContext(scn, eye_rule(L, scn, rules), rules, width, height)
    pool = [c for c in pool if ctx.ok(c.center)]
    vis = visibility_matrix(pool, scn)
    held = HeldOut(ctx.n_inst)
    n_eval = cover_with_primary(ctx, pool, vis, held)
    cover_missing(ctx, pool, vis, held)
    held.drop_redundant()
    queries, free = pick_query_views(pool, vis, held, k)
    targets = TargetedPool(ctx)
    add_targeted_queries(queries, targets)
    rescue_unserved(ctx, queries, held, targets)
    balance_slots(ctx, pool, vis, free, queries, held, targets)
    held.views.sort(key=lambda h: h.source)
    order = interleave_order([h.source for h in held.views], len(queries))
    return assemble(ctx, order, held, queries, len(pool), n_eval)
