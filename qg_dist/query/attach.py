"""Small clusters to the large ones they touch: the parts of a category's instances that phase 1's DBSCAN cut
off (a ledge of a facade, a lamp's pole under its head: border points within eps of the body, too few to
be core), joined back before each instance is tightened (qg_dist/query/cluster.py, ``phase1_all``).

    owner = attach(points, labels, mains, parts, eps)   # {part label: the main label it joins, or itself}

A part joins the main cluster holding the point nearest to any of its points when that point lies within
``eps``; a part joined this way passes its main on to the parts touching it (rounds until none joins). A
part that touches none joins the main whose box (grown by eps) holds its centroid (a canopy's loose leaves,
the nearest such main), else it stays on its own (the only bollard of a street, a category of small
things). Exact and O(n) memory: the points on a grid of edge eps (the DBSCAN grid of
qg_dist/query/dbscan.py), each part point scanning the 27 cells around its own; ``attach_reference`` is the
brute-force reference it is tested against.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from qg_dist.query.dbscan import _grid, _neighbour_slots


@nb.njit(cache=True, nogil=True)
def _nearest_owned(pts_s, ukeys, starts, ny, nz, eps2, owner_s, todo):
    """For each point index ``todo[t]`` (into the sorted points): (the squared distance to the nearest point
    with an owner >= 0 within eps, inf if none; that point's owner, -1 if none). Ties: the first in scan
    order."""
    m = todo.shape[0]
    best = np.full(m, np.inf)
    who = np.full(m, -1, np.int64)
    lo = np.empty(27, np.int64)
    hi = np.empty(27, np.int64)
    cell_of = np.empty(27, np.int64)
    for t in range(m):
        i = todo[t]
        # the point's cell: the one whose start range holds i
        c = np.searchsorted(starts, i, side="right") - 1
        _neighbour_slots(ukeys, starts, ukeys[c], ny, nz, lo, hi, cell_of)
        p0, p1, p2 = pts_s[i, 0], pts_s[i, 1], pts_s[i, 2]
        for k in range(27):
            for j in range(lo[k], hi[k]):
                if owner_s[j] < 0:
                    continue
                d0 = p0 - pts_s[j, 0]
                d1 = p1 - pts_s[j, 1]
                d2 = p2 - pts_s[j, 2]
                d = d0 * d0 + d1 * d1 + d2 * d2
                if d <= eps2 and d < best[t]:
                    best[t] = d
                    who[t] = owner_s[j]
    return best, who


def _decide(pending: set, cand_label: np.ndarray, d2: np.ndarray, who: np.ndarray) -> dict:
    """{part: the owner its nearest owned point within eps has} for the pending parts that touch one."""
    joined = {}
    for c in pending:
        sel = cand_label == c
        if not sel.any():
            continue
        k = np.flatnonzero(sel)[np.argmin(d2[sel])]  # the first of the nearest: deterministic
        if np.isfinite(d2[k]):
            joined[c] = int(who[k])
    return joined


def attach(points: np.ndarray, labels: np.ndarray, mains, parts, eps: float) -> dict:
    """{label: main label} for every label of ``mains`` (itself) and ``parts`` (the main it joins, or itself
    when it touches none), as the module docstring says. ``labels``: [n] int64 cluster of each point (-1:
    noise, never joined through)."""
    mains, parts = [int(c) for c in mains], [int(c) for c in parts]
    owner = {c: c for c in mains}
    if not parts or not mains:
        return {**owner, **{c: c for c in parts}}
    pts = np.asarray(points, np.float64)
    keep = np.isin(labels, np.asarray(mains + parts, np.int64))
    idx = np.flatnonzero(keep)
    pts_s, _cells, order, ukeys, starts, ny, nz = _grid(pts[idx], float(eps))
    lab_s = labels[idx][order]
    owner_s = np.where(np.isin(lab_s, mains), lab_s, -1).astype(np.int64)
    pending = set(parts)
    while pending:
        todo = np.flatnonzero(np.isin(lab_s, np.asarray(sorted(pending), np.int64)))
        d2, who = _nearest_owned(pts_s, ukeys, starts, ny, nz, float(eps) * float(eps), owner_s, todo)
        joined = _decide(pending, lab_s[todo], d2, who)
        if not joined:
            break
        for c, m in joined.items():
            owner[c] = m
            owner_s[lab_s == c] = m
            pending.discard(c)
    _boxed(pts, labels, owner, pending, eps)
    return owner


def _boxed(pts: np.ndarray, labels: np.ndarray, owner: dict, pending: set, eps: float) -> None:
    """The parts that touch nothing: each joins the main whose box (its joined parts in, grown by eps) holds
    the part's centroid, the one with the nearest centroid of those; else it is its own (``owner`` updated)."""
    mains = sorted({m for c, m in owner.items() if c not in pending})
    if pending and mains:
        lab = np.asarray(list(owner), np.int64)
        main_of = np.array([owner[int(c)] for c in lab], np.int64)
        boxes, centres = {}, {}
        for m in mains:
            p = pts[np.isin(labels, lab[main_of == m])]
            boxes[m] = (p.min(axis=0) - eps, p.max(axis=0) + eps)
            centres[m] = p.mean(axis=0)
    for c in sorted(pending):
        owner[c] = c
        if not mains:
            continue
        x = pts[labels == c].mean(axis=0)
        inside = [m for m in mains if np.all(x >= boxes[m][0]) and np.all(x <= boxes[m][1])]
        if inside:
            owner[c] = min(inside, key=lambda m: (float(np.sum((centres[m] - x) ** 2)), m))


def attach_reference(points: np.ndarray, labels: np.ndarray, mains, parts, eps: float) -> dict:
    """= ``attach`` by brute force over all pairs (small inputs): the reference."""
    mains, parts = [int(c) for c in mains], [int(c) for c in parts]
    owner = {c: c for c in mains}
    pts = np.asarray(points, np.float64)
    pending = set(parts)
    while pending and mains:
        owned = np.flatnonzero(np.isin(labels, np.asarray(list(owner), np.int64)))
        joined = {}
        for c in sorted(pending):
            mine = np.flatnonzero(labels == c)
            d2 = ((pts[mine, None, :] - pts[None, owned, :]) ** 2).sum(-1)
            d2 = np.where(d2 <= eps * eps, d2, np.inf)
            if not np.isfinite(d2).any():
                continue
            flat = np.argmin(d2)
            joined[c] = owner[int(labels[owned[flat % len(owned)]])]
        if not joined:
            break
        for c, m in joined.items():
            owner[c] = m
            pending.discard(c)
    _boxed(pts, labels, owner, pending, eps)
    return owner
