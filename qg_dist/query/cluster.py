"""Multi-stage adaptive density clustering of the fused candidates (DESIGN.md, method step 4).

The paper leaves the sub-steps loose; here they are exactly:

- **kNN scale.** ``knn_scale(X, q)`` = the q-quantile of the distance from a point to its k-th nearest
  neighbour (k = ``knn_k``), over a seeded sample of at most ``sample`` points (KD-tree, O(n) memory).
- **Phase 1.** DBSCAN(eps1 = knn_scale(F, eps_quantile), min_samples) on F; C1 = the largest cluster — or,
  given ``view_hits`` (per view, the indices of the points it lifted), the largest among the clusters seen
  by at least ``view_quorum`` times as many views as the best-seen cluster. A spurious mask blob lands
  somewhere else in every view, so the structure it hits is lifted by one or two views, however many
  points it brings, while the object is lifted by most views (measured in BENCHMARKS.md against the
  paper's plain "largest").
  With ``view_seen`` (per view, the indices of the points visible in it: they win a pixel), C1 then also
  takes every *supported* cluster within eps1 of it, transitively. DBSCAN links clusters through core
  points only, so a thin part whose joint holds too few points to be core (a lamp's pole under its head, a
  sign's post under its plate) is cut off although its border points lie within eps1 of the rest.
  Supported: lifted by >= quorum times the best cluster's views, or lifted in >= (1 + quorum) / 2 of the
  views it is visible in and in at least two. A thin part wins pixels in fewer views than the body, but
  where it is visible the mask covers it; a blob or another structure is visible in many views and lifted
  in one or two (measured on the tuning regimes: parts 0.90-1.00, blobs 0.14-0.50).
  With ``params.peer_join`` C1 first takes, however far, every *peer*: a cluster that competed with it (lifted
  by >= quorum times the best-seen cluster's views), lifted in >= (1 + quorum) / 2 of the views it is
  visible in, and holding >= min_sub_fraction of C1's points. An object whose joint no view sees comes
  out of phase 1 as two such clusters (a street lamp's head over a pole a canopy hides, a floor lamp's
  shade over its stand); the pieces a leaking mask takes along (a guitar stand's feet under SAM's masks,
  1-2% of the guitar each) are too small to be peers. It also takes a neighbouring object that the masks
  take in most views (measured in BENCHMARKS.md, "2026-12-25 peers").
  With ``view_parts`` (per view, the connected component of the mask each lifted point projects into,
  qg_dist/query/mask_parts.py) the join also takes a supported cluster however far it is when the views
  that lift both put it in one mask component with C1 (in >= 2 views and >= (1 + quorum) / 2 of them): a
  part that no Gaussian of the thin piece between wins a pixel of (a lamp's head over its base, a floor
  lamp's shade over its stand) leaves a gap in 3D, not in the masks. (Off by default, ``query.mask_join``:
  it also takes whatever a segmenter leaks into in every view, a guitar's stand under SAM's masks.)
- **Phase 2.** DBSCAN(eps2 = split_factor * eps1, min_samples) on C1 splits it into sub-clusters. With
  ``phase2 = "supported"`` (the default) and ``view_hits``, the sub-clusters that are not supported
  (lifted by fewer than ``view_quorum`` times the best-supported one's views, and with ``view_seen`` not
  lifted in enough of the views they are visible in) are dropped and C2 is the rest of C1 (its noise
  points included): an object keeps every part the views show, however it is shaped, and what one or two
  views brought along goes. With ``phase2 = "tightest"`` (the paper's SelectTightest, the ablation): among
  sub-clusters holding at least ``min_sub_fraction`` of C1, the one with the smallest mean pairwise
  distance is C2 (C1 with fewer than two). SelectTightest is biased against elongated and thin objects:
  halving eps breaks a pole into pieces and it keeps one (measured on street lamps in BENCHMARKS.md).
- **Phase 3.** DBSCAN(eps3 = knn_scale(C2, strict_quantile), strict_min_samples) on C2 — eps adapted to the
  local density of C2 —; "supported": the union of its clusters but the weakly supported ones (as phase 2,
  noise dropped); "tightest": its largest cluster. C2 itself if that leaves nothing.

All DBSCAN passes use the grid DBSCAN of qg_dist/query/dbscan.py: O(n) memory at 10^6 points.
``single_hdbscan`` is the ablation baseline (one HDBSCAN pass, largest cluster).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba as nb
import numpy as np

from qg_dist.config import QueryConfig
from qg_dist.query.attach import attach
from qg_dist.query.dbscan import dbscan
from qg_dist.query.knn import kth_neighbour_distance, nearest_within
from qg_dist.util.radix import group_by_key
from qg_dist.util.threads import thread_map


KNN_SAMPLE = 20000  # points sampled for a k-NN distance quantile
SEED = 0  # of every sample


@dataclass(frozen=True)
class ClusterParams:
    """The clustering fields of a QueryConfig (documented and checked there), with the sampling constants."""

    knn_k: int
    eps_quantile: float
    min_samples: int
    split_factor: float
    min_sub_fraction: float
    strict_quantile: float
    strict_min_samples: int
    view_quorum: float
    phase2: str = "supported"
    visible_support: bool = False
    peer_join: bool = False
    sample: int = KNN_SAMPLE
    seed: int = SEED

    @classmethod
    def of(cls, q: QueryConfig | None = None) -> "ClusterParams":
        q = QueryConfig() if q is None else q
        return cls(knn_k=q.knn_k, eps_quantile=q.eps_quantile, min_samples=q.min_samples,
                   split_factor=q.split_factor, min_sub_fraction=q.min_sub_fraction,
                   strict_quantile=q.strict_quantile, strict_min_samples=q.strict_min_samples,
                   view_quorum=q.view_quorum, phase2=q.phase2_select, visible_support=q.visible_support,
                   peer_join=q.peer_join)


@dataclass
class ClusterTrace:
    """What each phase kept (indices into the input points), for measurement and debugging."""

    eps: list[float] = field(default_factory=list)
    sizes: list[int] = field(default_factory=list)  # |C1|, |C2|, |C3|


def knn_scale(points: np.ndarray, k: int, quantile: float, *, sample: int = 20000, seed: int = 0) -> float:
    n = len(points)
    if n < 2:
        return 0.0
    k = min(k, n - 1)
    rng = np.random.default_rng(seed)
    q = points if n <= sample else points[rng.choice(n, sample, replace=False)]
    d = kth_neighbour_distance(points, q, k)  # q are points: each is its own 0-th neighbour
    return float(np.quantile(d, quantile))


def mean_pairwise_distance(points: np.ndarray, *, sample: int = 1500, seed: int = 0) -> float:
    """Mean distance over distinct pairs, exact up to ``sample`` points (a seeded subsample beyond)."""
    n = len(points)
    if n < 2:
        return 0.0
    p = points if n <= sample else points[np.random.default_rng(seed).choice(n, sample, replace=False)]
    d = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(-1))
    return float(d.sum() / (len(p) * (len(p) - 1)))


def _largest(labels: np.ndarray, view_hits: list[np.ndarray] | None = None, quorum: float = 0.5) -> np.ndarray:
    """Indices of the largest cluster (ties: lowest label); empty if all noise. With ``view_hits``, only
    clusters lifted by >= quorum * (the most views any cluster has) views compete."""
    ok = labels >= 0
    if not ok.any():
        return np.empty(0, np.int64)
    sizes = np.bincount(labels[ok]).astype(np.float64)
    if view_hits is not None:
        seen = _views_seen(labels, view_hits)
        sizes[seen < quorum * seen.max()] = -1.0
    return np.flatnonzero(labels == sizes.argmax())


def _supported(labels: np.ndarray, view_hits: list[np.ndarray], quorum: float,
               view_seen: list[np.ndarray] | None) -> np.ndarray:
    """bool [clusters]: lifted by >= quorum * the best cluster's views, or (``view_seen``) lifted in >= 2 views
    and in >= (1 + quorum) / 2 of the views it is visible in (module docstring)."""
    compete, share = _support_terms(labels, view_hits, quorum, view_seen)
    return compete | share if share is not None else compete


def _support_terms(labels: np.ndarray, view_hits: list[np.ndarray], quorum: float,
                   view_seen: list[np.ndarray] | None) -> tuple[np.ndarray, np.ndarray | None]:
    """The two halves of ``_supported``, bool [clusters] each: (lifted by >= quorum * the best cluster's views,
    ``_visible_share``; None without ``view_seen``)."""
    lifted = _views_seen(labels, view_hits)
    if len(lifted) == 0:
        return np.zeros(0, bool), (None if view_seen is None else np.zeros(0, bool))
    compete = lifted >= quorum * lifted.max()
    return compete, (None if view_seen is None else _visible_share(labels, lifted, view_seen, quorum))


def _visible_share(labels: np.ndarray, lifted: np.ndarray, view_seen: list[np.ndarray], quorum: float) -> np.ndarray:
    """bool [clusters]: lifted (``lifted``: views per cluster) in >= 2 views and in >= (1 + quorum) / 2 of the
    views it is visible in."""
    visible = np.maximum(_views_seen(labels, view_seen), lifted)  # lifted implies visible
    return (lifted >= 2) & (lifted >= 0.5 * (1.0 + quorum) * visible)


def _join_touching(points: np.ndarray, labels: np.ndarray, chosen: np.ndarray, view_hits: list[np.ndarray],
                   quorum: float, view_seen: list[np.ndarray], eps: float,
                   view_parts: list[np.ndarray] | None = None, hull=None,
                   peers: float | None = None) -> np.ndarray:
    """``chosen`` (indices of one cluster) and every supported cluster with a point within ``eps`` of it,
    or (``view_parts``: per view, the mask component of each of its hits, query/mask_parts.py) that the
    masks join to it, or (``hull(core)(idx)``: the mask-consistency scores of points ``idx`` in the views
    that show ``core``, NaN without evidence) that lies inside the masks of the views showing ``chosen``,
    repeated until none is left (sorted indices). With ``peers`` (a share), first every cluster however far
    that competed with ``chosen`` (lifted by >= quorum times the best-seen cluster's views), is lifted in
    >= (1 + quorum) / 2 of the views it is visible in (``_visible_share``) and holds >= peers * |chosen|
    points: two large parts of one object that no view sees joined (module docstring)."""
    compete, share = _support_terms(labels, view_hits, quorum, view_seen)
    own = int(labels[chosen[0]])
    others = {int(c): np.flatnonzero(labels == c) for c in np.flatnonzero(compete | share) if c != own}
    members, member_labels = [chosen], {own}
    if peers is not None and others:  # the clusters that competed with chosen, lifted wherever visible
        big = np.bincount(labels[labels >= 0], minlength=len(compete)) >= peers * len(chosen)
        for c in np.flatnonzero(compete & share & big):
            if int(c) in others:
                members.append(others.pop(int(c)))
                member_labels.add(int(c))
    parts = _cluster_parts(labels, view_hits, view_parts) if view_parts is not None and others else None
    score = hull(chosen) if hull is not None and others else None  # the views showing chosen: found once
    inside = {c: _inside_hull(score(idx), quorum) for c, idx in others.items()} if score is not None else {}
    while others:  # one grid over the members per round; a chain of parts takes a round per link
        keys = list(others)
        cand = np.concatenate([others[c] for c in keys])
        owner = np.repeat(np.arange(len(keys)), [len(others[c]) for c in keys])
        near = np.full(len(keys), np.inf)
        # only d <= eps is asked of near: the bounded search gives the same answers
        np.minimum.at(near, owner, nearest_within(points[np.concatenate(members)], points[cand], eps))
        join = [c for c, d in zip(keys, near) if d <= eps]
        if parts is not None:
            join += [c for c, d in zip(keys, near) if d > eps and _mask_joined(parts, member_labels, c, quorum)]
        join += [c for c in keys if inside.get(c) and c not in join  # not a part the masks keep apart
                 and (parts is None or not _mask_separated(parts, member_labels, c, quorum))]
        if not join:
            break
        for c in join:
            members.append(others.pop(c))
            member_labels.add(c)
    return np.sort(np.concatenate(members)) if len(members) > 1 else chosen


def _inside_hull(scores: np.ndarray, quorum: float) -> bool:
    """Whether a cluster lies inside the masks of the chosen cluster's views: most of its points have
    evidence, and >= (1 + quorum) / 2 of those pass (consistency score >= 0.5)."""
    ok = ~np.isnan(scores)
    return bool(ok.mean() >= 0.5 and (scores[ok] >= 0.5).mean() >= 0.5 * (1.0 + quorum)) if len(scores) else False


def _cluster_parts(labels: np.ndarray, view_hits: list[np.ndarray], view_parts: list[np.ndarray]) -> list[dict]:
    """Per view: {cluster: the set of mask components its lifted points project into}."""
    out = []
    for hit, part in zip(view_hits, view_parts):
        lab = labels[hit]
        ok = (lab >= 0) & (part >= 0)
        d: dict[int, set] = {}
        for c, k in set(zip(lab[ok].tolist(), part[ok].tolist())):
            d.setdefault(c, set()).add(k)
        out.append(d)
    return out


def _shared_parts(parts: list[dict], member_labels: set, c: int) -> tuple[int, int]:
    """(views that lift both the members and cluster ``c``, those of them that put both in one mask
    component)."""
    both = share = 0
    for d in parts:
        b = d.get(c)
        if not b:
            continue
        a = set().union(*(d.get(m, ()) for m in member_labels))
        if a:
            both += 1
            share += bool(a & b)
    return both, share


def _mask_joined(parts: list[dict], member_labels: set, c: int, quorum: float) -> bool:
    """Whether the views that lift both the members and cluster ``c`` put them in one mask component, in at
    least two views and in >= (1 + quorum) / 2 of the views that lift both (query/mask_parts.py)."""
    both, share = _shared_parts(parts, member_labels, c)
    return share >= 2 and share >= 0.5 * (1.0 + quorum) * both


def _mask_separated(parts: list[dict], member_labels: set, c: int, quorum: float) -> bool:
    """Whether the views that lift both put them in different mask components, in more than
    (1 - quorum) / 2 of them (two objects one mask takes, each its own region)."""
    both, share = _shared_parts(parts, member_labels, c)
    return both > 0 and share < 0.5 * (1.0 + quorum) * both


def _views_seen(labels: np.ndarray, view_hits: list[np.ndarray]) -> np.ndarray:
    """[clusters] how many views lift at least one point of each cluster (labels: -1 noise): a kernel pass
    over each view's hits (``_views_seen_reference``: numpy's unique per view)."""
    n = int(labels.max()) + 1 if len(labels) and labels.max() >= 0 else 0
    seen = np.zeros(n, np.int64)
    if n == 0:
        return seen
    last = np.full(n, -1, np.int64)  # the last view that counted each cluster
    lab = np.ascontiguousarray(labels, np.int64)
    for v, hit in enumerate(view_hits):
        _count_view(lab, np.ascontiguousarray(hit, np.int64), v, last, seen)
    return seen


@nb.njit(cache=True, nogil=True)
def _count_view(labels, hit, v, last, seen):  # seen[c] += 1 for each cluster c that view v's hits touch
    for t in range(hit.shape[0]):
        c = labels[hit[t]]
        if c >= 0 and last[c] != v:
            last[c] = v
            seen[c] += 1


def _views_seen_reference(labels: np.ndarray, view_hits: list[np.ndarray]) -> np.ndarray:
    """``_views_seen`` by numpy: the reference."""
    n = int(labels.max()) + 1 if len(labels) and labels.max() >= 0 else 0
    seen = np.zeros(n, np.int64)
    for hit in view_hits:
        lab = labels[hit]
        seen[np.unique(lab[lab >= 0])] += 1
    return seen


def _sub_hits(view_hits: list[np.ndarray], members: np.ndarray, n: int) -> list[np.ndarray]:
    """``view_hits`` (indices into n points) restricted and re-indexed to the subset ``members``."""
    pos = np.full(n, -1, np.int64)
    pos[members] = np.arange(len(members))
    return [q[q >= 0] for q in (pos[h] for h in view_hits)]


def _weak(labels: np.ndarray, view_hits: list[np.ndarray], quorum: float,
          view_seen: list[np.ndarray] | None = None) -> np.ndarray:
    """bool [n]: points of the clusters that are not supported (``_supported``); noise is not weak."""
    ok = _supported(labels, view_hits, quorum, view_seen)
    if len(ok) == 0:
        return np.zeros(len(labels), bool)
    return np.isin(labels, np.flatnonzero(~ok))


def _tightest(points: np.ndarray, c1: np.ndarray, sub: np.ndarray, p: ClusterParams) -> np.ndarray:
    """The paper's SelectTightest: the sub-cluster (>= min_sub_fraction of C1) of smallest mean pairwise
    distance (C1 itself with fewer than two)."""
    valid = sub[sub >= 0]
    sizes = np.bincount(valid) if len(valid) else np.empty(0, np.int64)
    cands = np.flatnonzero(sizes >= p.min_sub_fraction * len(c1))
    if len(cands) < 2:
        return c1
    spread = [mean_pairwise_distance(points[c1[sub == c]], seed=p.seed) for c in cands]
    return c1[sub == cands[int(np.argmin(spread))]]


def _tighten(points: np.ndarray, c1: np.ndarray, eps1: float, p: ClusterParams, trace: ClusterTrace,
             view_hits: list[np.ndarray] | None = None, view_seen: list[np.ndarray] | None = None) -> np.ndarray:
    """Phases 2 and 3 on one phase-1 cluster (indices into points). With ``view_hits`` and ``p.phase2 ==
    "supported"`` both phases drop only the parts the views do not support (see ``multi_stage``); else
    phase 2 keeps the tightest sub-cluster and phase 3 the largest cluster."""
    sub = dbscan(points[c1], p.split_factor * eps1, p.min_samples)
    trace.eps.append(p.split_factor * eps1)
    by_views = view_hits is not None and p.phase2 == "supported"
    if by_views:
        seen2 = _sub_hits(view_seen, c1, len(points)) if view_seen is not None else None
        c2 = c1[~_weak(sub, _sub_hits(view_hits, c1, len(points)), p.view_quorum, seen2)]
    else:
        c2 = _tightest(points, c1, sub, p)
    trace.sizes.append(len(c2))
    eps3 = knn_scale(points[c2], p.knn_k, p.strict_quantile, sample=p.sample, seed=p.seed)
    trace.eps.append(eps3)
    if eps3 <= 0:
        trace.sizes.append(len(c2))
        return c2
    strict = dbscan(points[c2], eps3, p.strict_min_samples)
    if by_views:
        seen3 = _sub_hits(view_seen, c2, len(points)) if view_seen is not None else None
        c3 = c2[(strict >= 0) & ~_weak(strict, _sub_hits(view_hits, c2, len(points)), p.view_quorum, seen3)]
    else:
        c3 = c2[_largest(strict)]
    if len(c3) == 0:
        c3 = c2
    trace.sizes.append(len(c3))
    return c3


def multi_stage(points: np.ndarray, params: ClusterParams | None = None, *,
                view_hits: list[np.ndarray] | None = None,
                view_seen: list[np.ndarray] | None = None,
                view_parts: list[np.ndarray] | None = None, hull=None) -> tuple[np.ndarray, ClusterTrace]:
    """Indices into ``points`` [n, 3] of the retrieved instance, and the per-phase trace.
    ``view_hits``: per view, indices of the points it lifted (phase 1 then needs a view quorum);
    ``view_seen``: per view (the same views), indices of the points visible in it (used with
    ``params.visible_support``: the support of thin parts and phase 1's join, module docstring);
    ``view_parts``: per view, the mask component of each of its hits (query/mask_parts.py): phase 1's join
    then also takes the supported clusters the masks join to C1; ``hull(core)(idx)`` (mask-consistency
    scores of points idx in the views showing core): it also takes those inside the masks of C1's views.
    ``params`` default: the QueryConfig defaults."""
    params = ClusterParams.of() if params is None else params
    trace = ClusterTrace()
    pts = np.asarray(points, np.float64)
    if len(pts) <= params.min_samples:
        return np.arange(len(pts)), trace
    eps1 = knn_scale(pts, params.knn_k, params.eps_quantile, sample=params.sample, seed=params.seed)
    if eps1 <= 0:
        return np.arange(len(pts)), trace
    trace.eps.append(eps1)
    labels = dbscan(pts, eps1, params.min_samples)
    c1 = _largest(labels, view_hits, params.view_quorum)
    seen = view_seen if (params.visible_support and view_hits is not None) else None
    if seen is not None and len(c1):
        c1 = _join_touching(pts, labels, c1, view_hits, params.view_quorum, seen, eps1, view_parts, hull,
                            peers=params.min_sub_fraction if params.peer_join else None)
    trace.sizes.append(len(c1))
    if len(c1) == 0:
        return c1, trace
    return _tighten(pts, c1, eps1, params, trace, view_hits, seen), trace


def visibly_supported(labels: np.ndarray, view_hits: list[np.ndarray], quorum: float,
                      view_seen: list[np.ndarray]) -> np.ndarray:
    """bool [clusters]: lifted in >= 2 views and in >= (1 + quorum) / 2 of the views it is visible in: the
    second half of ``_supported``, which compares a cluster with no other (a category's instances are seen
    by as many views as happen to face them)."""
    return _visible_share(labels, _views_seen(labels, view_hits), view_seen, quorum)


def phase1_all(points: np.ndarray, params: ClusterParams | None = None, *, min_size: int = 20,
               min_fraction: float = 0.02, view_hits: list[np.ndarray] | None = None,
               view_seen: list[np.ndarray] | None = None, parts: bool = True) -> tuple[float, list[np.ndarray]]:
    """Phase 1 of the multi-instance variant: (eps1, its clusters as sorted indices into ``points``, in label
    order): every cluster with >= max(min_size, min_fraction * n) points; with ``view_hits`` and ``view_seen``
    (per view, the indices of the points it lifts and of those visible in it) and ``parts``, also every
    smaller one ``visibly_supported`` (a bollard among buildings, the 30th car of a street: a share of n or a
    count of points is one scene's scale; a blob of a wrong mask is lifted in one or two of the views that
    see it), joined to the large cluster it touches or lies in the box of (query/attach.py), else on its
    own. eps1 is 0 when phase 1 does not run (at most min_samples points, or no spread: the points are one
    cluster then)."""
    params = ClusterParams.of() if params is None else params
    pts = np.asarray(points, np.float64)
    if len(pts) <= params.min_samples:
        return 0.0, ([np.arange(len(pts))] if len(pts) else [])
    eps1 = knn_scale(pts, params.knn_k, params.eps_quantile, sample=params.sample, seed=params.seed)
    if eps1 <= 0:
        return 0.0, [np.arange(len(pts))]
    labels = dbscan(pts, eps1, params.min_samples)
    valid = labels[labels >= 0]
    if len(valid) == 0:
        return eps1, []
    sizes = np.bincount(valid)
    big = sizes >= max(min_size, min_fraction * len(pts))
    if view_hits is None or view_seen is None or not parts:
        return eps1, _members(labels, np.flatnonzero(big))
    small = np.flatnonzero(visibly_supported(labels, view_hits, params.view_quorum, view_seen) & ~big)
    owner = attach(pts, labels, np.flatnonzero(big), small, eps1)  # a part touching a large cluster is of it
    kept = sorted(owner)
    groups: dict[int, list[np.ndarray]] = {}
    for c, m in zip(kept, _members(labels, np.asarray(kept, np.int64))):
        groups.setdefault(owner[c], []).append(m)
    return eps1, [np.sort(np.concatenate(groups[g])) if len(groups[g]) > 1 else groups[g][0] for g in sorted(groups)]


def split_views(members: list[np.ndarray], n: int, view_idx: list[np.ndarray]) -> list[list[np.ndarray]]:
    """Per cluster of ``members`` (disjoint sorted indices into n points), per view of ``view_idx`` (sorted
    indices into the n points), that view's indices inside the cluster, numbered within it: what
    ``_sub_hits(view_idx, members[k], n)`` gives, for all clusters in one pass over each view."""
    owner = np.full(n, -1, np.int64)
    local = np.zeros(n, np.int64)
    for k, m in enumerate(members):
        owner[m] = k
        local[m] = np.arange(len(m))
    out: list[list[np.ndarray]] = [[] for _ in members]
    for idx in view_idx:  # stable: each cluster's indices stay increasing
        grouped, bounds = group_by_key(owner[idx], local[idx], len(members))
        for k in range(len(members)):
            out[k].append(grouped[bounds[k]:bounds[k + 1]])
    return out


def tighten_one(points: np.ndarray, c1: np.ndarray, eps1: float, params: ClusterParams | None = None, *,
                view_hits: list[np.ndarray] | None = None, view_seen: list[np.ndarray] | None = None) -> np.ndarray:
    """Phases 2-3 of the multi-instance variant on one phase-1 cluster (``phase1_all``'s eps1 and one of its
    clusters): indices into ``points``; ``c1`` itself when phase 1 did not run (eps1 = 0). With ``view_hits``
    (and ``view_seen``) for ``points``, the phases drop only the parts the views do not support, as a single
    query's (``params.phase2 == "supported"``)."""
    params = ClusterParams.of() if params is None else params
    if eps1 <= 0:
        return c1
    return _tighten(np.asarray(points, np.float64), c1, eps1, params, ClusterTrace(), view_hits, view_seen)


def tighten_in_views(points: np.ndarray, c1: np.ndarray, eps1: float, params: ClusterParams,
                     hits: list[np.ndarray], seen: list[np.ndarray]) -> np.ndarray:
    """``tighten_one`` of cluster ``c1`` (sorted indices into points) on its own points, with its views'
    hits and visibility numbered within it (``split_views``): indices into ``points``, sorted."""
    return c1[tighten_one(points[c1], np.arange(len(c1)), eps1, params, view_hits=hits, view_seen=seen)]


def multi_stage_all(points: np.ndarray, params: ClusterParams | None = None, *, min_size: int = 20,
                    min_fraction: float = 0.02, view_hits: list[np.ndarray] | None = None,
                    view_seen: list[np.ndarray] | None = None, parts: bool = True) -> list[np.ndarray]:
    """Multi-instance variant: every phase-1 cluster ``phase1_all`` returns is tightened on its own (phases
    2-3, with the views when given; the clusters on threads, util/threads.py); returned largest first (ties:
    in label order)."""
    params = ClusterParams.of() if params is None else params
    pts = np.asarray(points, np.float64)
    eps1, members = phase1_all(pts, params, min_size=min_size, min_fraction=min_fraction, view_hits=view_hits,
                               view_seen=view_seen, parts=parts)
    if view_hits is None or view_seen is None:
        out = thread_map(lambda c1: tighten_one(pts, c1, eps1, params), members, cost=len)
    else:
        hits, seen = split_views(members, len(pts), view_hits), split_views(members, len(pts), view_seen)
        out = thread_map(lambda k: tighten_in_views(pts, members[k], eps1, params, hits[k], seen[k]),
                         range(len(members)), cost=lambda k: len(members[k]))
    return sorted(out, key=len, reverse=True)


def _members(labels: np.ndarray, clusters: np.ndarray) -> list[np.ndarray]:
    """``[np.flatnonzero(labels == c) for c in clusters]`` in one sort instead of a pass per cluster."""
    order = np.argsort(labels, kind="stable")  # stable: each cluster's indices stay increasing
    bounds = np.searchsorted(labels[order], np.stack([clusters, clusters + 1]))
    return [order[a:b] for a, b in zip(bounds[0], bounds[1])]


def single_hdbscan(points: np.ndarray, *, min_cluster_size: int = 20) -> np.ndarray:
    """Ablation baseline: one sklearn HDBSCAN pass, the largest cluster. Memory: sklearn's KD-tree HDBSCAN,
    O(n * min_samples); large inputs are best subsampled by the caller."""
    from sklearn.cluster import HDBSCAN

    pts = np.asarray(points, np.float64)
    if len(pts) < max(2, min_cluster_size):
        return np.arange(len(pts))
    labels = HDBSCAN(min_cluster_size=min_cluster_size, copy=True).fit(pts).labels_
    return _largest(labels)
