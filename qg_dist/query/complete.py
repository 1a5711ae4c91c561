"""Recall completion: Gaussians of the instance that never win a pixel.

Raw max-weight lifting only finds Gaussians that win some mask pixel; second surface layers, thin parts,
interiors and small splats never do. After clustering, the instance's centres are voxelised (``resolution``
voxels along its longest side), the occupied voxels are grown by ``dilate`` voxels and their enclosed holes
filled (a closed hull), and every scene Gaussian whose centre falls in the hull is added — unless the views
argue against it: a Gaussian that won more pixels outside the masks than inside (e.g. the road under a car,
a wall behind a lamp) is left out. Cost: one pass over the Gaussians inside the instance's box.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from qg_dist.query.lift import Votes
from qg_dist.query.positions import as_positions
from qg_dist.query.voxels import dilate as dilate_grid, fill_holes
from qg_dist.util.narrow import col_bounds, col_mean, rows_all
from qg_dist.util.sorted_sets import in_sorted, sorted_unique, union_sorted


def hull_members(core_pos: np.ndarray, cand_pos: np.ndarray, *, resolution: int = 96, dilate: int = 1) -> np.ndarray:
    """bool [m]: which of cand_pos [m, 3] fall inside the closed, dilated voxel hull of core_pos [n, 3]."""
    if len(core_pos) == 0 or len(cand_pos) == 0:
        return np.zeros(len(cand_pos), bool)
    lo, hi = col_bounds(core_pos)
    cell = max(float((hi - lo).max()) / resolution, 1e-6)
    pad = dilate + 1
    origin = lo - pad * cell
    shape = np.floor((hi - origin) / cell).astype(int) + pad + 1
    grid = np.zeros(shape, bool)
    k = np.floor((core_pos - origin) / cell).astype(int)
    grid[k[:, 0], k[:, 1], k[:, 2]] = True
    if dilate:
        grid = dilate_grid(grid, dilate)
    grid = fill_holes(grid)
    kc = np.floor((cand_pos - origin) / cell).astype(int)
    inside = rows_all((kc >= 0) & (kc < shape))
    out = np.zeros(len(cand_pos), bool)
    out[inside] = grid[kc[inside, 0], kc[inside, 1], kc[inside, 2]]
    return out


def convex_members(core_pos: np.ndarray, cand_pos: np.ndarray, *, margin: float = 0.0) -> np.ndarray:
    """bool [m]: which of cand_pos fall inside the convex hull of core_pos grown by ``margin`` (a lifted
    shell seen from one side is open; its convex hull still closes it).

    A point is inside when it lies on the inner side of every facet plane of the hull (qhull's outward unit
    normals n and offsets d: n.x + d <= 0, to a tolerance of 1e-9 of the hull's size). A numba kernel tests
    each candidate in the hull's box facet by facet and stops at the first facet it is outside of, so the
    cost is about (candidates inside) x (facets); point location in a Delaunay triangulation of the hull
    (``convex_members_delaunay``) is the reference it is tested against."""
    from scipy.spatial import ConvexHull, QhullError

    if len(core_pos) < 5 or len(cand_pos) == 0:
        return hull_members(core_pos, cand_pos, resolution=8, dilate=1)
    try:
        verts = _grown_hull_vertices(core_pos, margin)
        hull = ConvexHull(verts)
    except QhullError:  # flat or degenerate: fall back to the voxel hull
        return hull_members(core_pos, cand_pos, resolution=32, dilate=1)
    normals, offsets = hull.equations[:, :3], hull.equations[:, 3]
    vlo, vhi = col_bounds(verts)
    tol = 1e-9 * max(float((vhi - vlo).max()), 1e-12)
    return _inside_facets(np.ascontiguousarray(cand_pos, np.float64), np.ascontiguousarray(normals, np.float64),
                          np.ascontiguousarray(offsets, np.float64), vlo - tol,
                          vhi + tol, tol)


@nb.njit(parallel=True, cache=True, nogil=True)
def _inside_facets(pts, normals, offsets, lo, hi, tol):
    """bool [m]: the points on the inner side of every facet plane (n.x + d <= tol), each tested facet by
    facet until the first it is outside of, after its box test."""
    m, f = pts.shape[0], normals.shape[0]
    out = np.zeros(m, np.bool_)
    for i in nb.prange(m):
        x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
        if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]):  # NaN: outside
            continue
        inside = True
        for k in range(f):
            if normals[k, 0] * x + normals[k, 1] * y + normals[k, 2] * z + offsets[k] > tol:
                inside = False
                break
        out[i] = inside
    return out


def _grown_hull_vertices(core_pos: np.ndarray, margin: float) -> np.ndarray:
    """The convex hull vertices of core_pos, pushed outwards from its centre by ``margin``."""
    from scipy.spatial import ConvexHull

    verts = core_pos[ConvexHull(core_pos).vertices]
    if margin > 0:
        d = verts - col_mean(core_pos)
        verts = verts + margin * d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return verts


def convex_members_delaunay(core_pos: np.ndarray, cand_pos: np.ndarray, *, margin: float = 0.0) -> np.ndarray:
    """The slow reference of ``convex_members``: point location in a Delaunay triangulation of the grown
    hull's vertices (inside when some simplex holds the point)."""
    from scipy.spatial import Delaunay, QhullError

    if len(core_pos) < 5 or len(cand_pos) == 0:
        return hull_members(core_pos, cand_pos, resolution=8, dilate=1)
    try:
        return Delaunay(_grown_hull_vertices(core_pos, margin)).find_simplex(cand_pos) >= 0
    except QhullError:
        return hull_members(core_pos, cand_pos, resolution=32, dilate=1)


def box_members(core_pos: np.ndarray, cand_pos: np.ndarray, *, margin: float = 0.0) -> np.ndarray:
    """bool [m]: which of cand_pos fall inside the oriented bounding box of core_pos grown by ``margin`` on
    every side: the instance's whole extent, hidden sides and undersides included, which a convex hull of
    the visible part (seen from few views: one side and the top) cuts off. The box is the smaller of the
    one on core_pos's principal axes and the one on the scene's axes: the principal axes of a shell seen from
    one side tilt towards that side (its top and one wall correlate), and a tilted box misses the far
    underside and takes in the ground; an object rotated in the scene is boxed tightest on its own axes."""
    if len(core_pos) == 0 or len(cand_pos) == 0:
        return np.zeros(len(cand_pos), bool)
    centre = col_mean(core_pos)
    options = [np.eye(3)]
    if len(core_pos) >= 4:
        _, vecs = np.linalg.eigh(np.cov((core_pos - centre).T))
        options.append(vecs.T)  # rows: the principal axes
    boxes = []
    for axes in options:
        a = (core_pos - centre) @ axes.T
        lo, hi = col_bounds(a)
        boxes.append((float(np.prod(hi - lo + 2 * margin)), axes, lo - margin, hi + margin))
    _, axes, lo, hi = min(boxes, key=lambda b: b[0])
    b = (cand_pos - centre) @ axes.T
    return rows_all((b >= lo) & (b <= hi))


def support_members(core_pos: np.ndarray, cand_pos: np.ndarray, up: np.ndarray, *, margin: float = 0.0,
                    bins: int = 64) -> np.ndarray:
    """``support_column(...)[0]``."""
    return support_column(core_pos, cand_pos, up, margin=margin, bins=bins)[0]


def support_column(core_pos: np.ndarray, cand_pos: np.ndarray, up: np.ndarray, *, margin: float = 0.0,
                   bins: int = 64, ground: str = "densest", widen: float = 0.0,
                   widen_max: float = np.inf) -> tuple[np.ndarray, float | None]:
    """bool [m]: which of cand_pos lie in the column under core_pos down to what it rests on. An object
    seen from above (a roof, a canopy, a car's top) lifts its top only; things rest on the ground, so its
    unseen part is the column under its top. The column: the core's footprint on the plane normal to
    ``up`` (the box on the footprint's principal axes, grown by ``margin``), below the core's lowest centre. The ground: the
    densest of ``bins`` height bins of the candidates in the column (a ground layer spans the whole
    footprint; walls, a trunk or legs spread over heights); the column ends one bin above it. Nothing when
    the column holds fewer than 128 candidates (2 bins' worth of 64, however many bins: the object floats,
    or nothing is under it). ``widen``: the footprint also grown on each side by that share of its narrower
    side, at most ``widen_max``.
    ``ground="lowest"``: the densest of the lowest quarter of the bins
    (things rest on the ground: under a street lamp's head, the rest of the head is denser than the ground
    under it, and a car parked under its arm is denser than the street).
    Returns (the members, the height along ``up`` where the column ends, None where no ground was found)."""
    if ground not in ("densest", "lowest"):
        raise ValueError(f"unknown ground {ground!r} (densest, lowest)")
    out = np.zeros(len(cand_pos), bool)
    if len(core_pos) < 3 or len(cand_pos) == 0:
        return out, None
    col, ch = column_heights(core_pos, cand_pos, up, margin=margin, widen=widen, widen_max=widen_max)
    if col.sum() < 2 * 64:
        return out, None
    if ground == "lowest":  # from the column's 0.5% height quantile: a stray Gaussian below the ground is not it
        counts, edges = np.histogram(ch[col], bins=bins, range=(float(np.quantile(ch[col], 0.005)),
                                                               float(ch[col].max())))
        counts = counts[:max(bins // 4, 1)]
    else:
        counts, edges = np.histogram(ch[col], bins=bins)
    top = edges[int(np.argmax(counts)) + 1]
    out[col] = ch[col] > top
    return out, float(top)


def column_heights(core_pos: np.ndarray, cand_pos: np.ndarray, up: np.ndarray, *,
                   margin: float = 0.0, widen: float = 0.0,
                   widen_max: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """(bool [m]: which of cand_pos lie in the column under core_pos [n >= 3, 3], float [m]: every
    candidate's height along ``up``). The column: the core's footprint on the plane normal to ``up`` (the
    box on the footprint's principal axes, grown by ``margin`` and by ``widen`` times its narrower side,
    at most ``widen_max``),
    below the core's lowest centre."""
    up = np.asarray(up, np.float64)
    up = up / max(float(np.linalg.norm(up)), 1e-12)
    h = core_pos @ up
    flat = core_pos - np.outer(h, up)
    centre = col_mean(flat)
    _, vecs = np.linalg.eigh(np.cov((flat - centre).T))
    axes = vecs[:, ::-1].T[:2]  # the two largest principal axes: they span the plane normal to up
    a = (flat - centre) @ axes.T
    lo, hi = col_bounds(a)
    grow = margin + min(widen * float((hi - lo).min()), widen_max)
    lo, hi = lo - grow, hi + grow
    ch = cand_pos @ up
    b = (cand_pos - np.outer(ch, up) - centre) @ axes.T
    return rows_all((b >= lo) & (b <= hi)) & (ch < h.min()), ch


def deep_column(positions, core_pos: np.ndarray, up: np.ndarray, *, margin: float, doublings: int = 3,
                bins: int = 64, widen: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, float | None, int]:
    """(the column's candidate ids, their positions, which of them ``support_column`` keeps, the ground
    height or None, how many times the search went deeper): the column under core_pos searched to 3 times
    the core's extent below it, and twice as deep again (at most ``doublings`` times) while what the column
    holds reaches into the lowest quarter of the searched depth: something stands on a ground below it.
    The core's size does not say how high it stands: a street lamp's head (1.9 m long) is 6.5 m up, a
    tower's roof 100 m. "Reaches": at least 8 of its Gaussians, and 1% of them (a stray Gaussian below the
    street is not something standing there). The histogram gets twice the bins each time the search
    deepens, so its bins are no coarser than those of 3 extents.
    A column searched deeper stands under a top small for its height (a lamp's head, a traffic light's
    box): it ends on the densest of its lowest bins (``support_column``'s "lowest": the rest of the head
    is denser than the ground under it) and its footprint is widened on each side by ``widen`` times its
    narrower side, at most 4 of the core's point spacings (the 0.9 quantile of its 8th-neighbour distances:
    the pole stands half outside the head's footprint, and what touches a tower's wall is not the tower's);
    what of it joins the core is the caller's to
    decide (``connected_to``). A column that reached the ground in 3 extents is as it was: under a roof, a
    car's top or a canopy, the whole column is the object's, down to the densest layer."""
    up = np.asarray(up, np.float64) / max(float(np.linalg.norm(up)), 1e-12)
    lo, hi = col_bounds(core_pos)
    depth = 3.0 * float(np.linalg.norm(hi - lo)) + margin
    base = float((core_pos @ up).min())
    for k in range(doublings + 1):
        below_lo, below_hi = np.minimum(lo, lo - depth * up), np.maximum(hi, hi - depth * up)
        col, col_pos = positions.in_box_positions(below_lo - margin, below_hi + margin)
        col_pos = col_pos.astype(np.float64)
        if k == doublings or len(core_pos) < 3 or len(col_pos) == 0:
            break
        inside, ch = column_heights(core_pos, col_pos, up, margin=margin)
        low = int((ch[inside] < base - 0.75 * depth).sum())
        if low < max(_REACH_MIN, _REACH_SHARE * int(inside.sum())):  # a stray Gaussian below the street is not
            break                                                     # something standing on a ground
        depth *= 2.0
    deep = k > 0
    widen_max = 0.0
    if deep and widen > 0:  # the box read covers the widened footprint on any axes
        from qg_dist.query.cluster import knn_scale

        widen_max = _WIDEN_SPACINGS * knn_scale(core_pos, 8, 0.9)
        reach = margin + min(widen * float((hi - lo).max()), widen_max)
        col, col_pos = positions.in_box_positions(below_lo - reach, below_hi + reach)
        col_pos = col_pos.astype(np.float64)
    under, top = support_column(core_pos, col_pos, up, margin=margin, bins=bins << k,
                                ground="lowest" if deep else "densest", widen=widen if deep else 0.0,
                                widen_max=widen_max)
    return col, col_pos, under, top, k


_REACH_MIN, _REACH_SHARE = 8, 0.01  # deeper: at least this many, and this share, of the column in its lowest quarter
_WIDEN_SPACINGS = 4.0  # the widening is at most this many of the core's point spacings


def connected_to(core_pos: np.ndarray, pts: np.ndarray, *, k: int = 8, quantile: float = 0.9,
                 crowded: int = 256) -> np.ndarray:
    """bool [m]: which of pts [m, 3] join core_pos through chains of points (of pts and the core) each within
    eps of the next: eps the ``quantile`` of the k-th neighbour distances of pts and the core together, the
    spacing of what they are made of. A column under a lamp's head holds its pole and a van parked under its
    arm; the pole hangs from the head, the van stands apart.

    Single-link DBSCAN (min_samples 1) compares the points of a grid cell with each other, which is
    quadratic in a cell's count: where the column is much denser in places than eps says (a clump beside a
    sparse spread), cells of more than ``crowded`` points are first merged into one point per cube of eps/4
    diagonal (its centroid), and those are linked within 1.5 eps: every chain of the points is kept (two
    points within eps lie in cubes whose centroids are within 1.5 eps), and points up to 2 eps apart may
    join."""
    from qg_dist.query.cluster import knn_scale
    from qg_dist.query.dbscan import dbscan

    if len(pts) == 0 or len(core_pos) == 0:
        return np.zeros(len(pts), bool)
    both = np.concatenate([core_pos, pts]).astype(np.float64)
    eps = knn_scale(both, k, quantile)
    if not eps > 0:
        return np.zeros(len(pts), bool)
    lo = col_bounds(both)[0]
    _, per_cell = np.unique(np.floor((both - lo) / eps).astype(np.int64), axis=0, return_counts=True)
    if per_cell.max() <= crowded:
        labels = dbscan(both, eps, 1)
    else:
        side = eps / (4.0 * np.sqrt(3.0))
        _, cube, n_in = np.unique(np.floor((both - lo) / side).astype(np.int64), axis=0, return_inverse=True,
                                  return_counts=True)
        cube = cube.reshape(-1)
        centres = np.stack([np.bincount(cube, both[:, a], len(n_in)) for a in range(3)], axis=1) / n_in[:, None]
        labels = dbscan(centres, 1.5 * eps, 1)[cube]
    mine = np.unique(labels[:len(core_pos)])
    return np.isin(labels[len(core_pos):], mine[mine >= 0])


def under_members(core_pos: np.ndarray, cand_pos: np.ndarray, up: np.ndarray, *, cells: int = 32) -> np.ndarray:
    """bool [m]: which of cand_pos lie under the core's own surface and above its lowest point: the hollow
    of a shell seen from the side and above. Views around a tree see its canopy's top and flanks, never its
    underside; its convex hull keeps the top cap only, and a voxel hull open underneath fills nothing. The
    core's footprint on the plane normal to ``up`` is cut into ``cells`` squares along its longer side; in
    each square the core occupies, a candidate below the core's lowest centre there, and above the core's
    lowest centre anywhere, is under it. What is below the whole core (the ground, a trunk, a guitar's
    stand and its feet) is not: that is another object, or one the views saw."""
    up = np.asarray(up, np.float64)
    up = up / max(float(np.linalg.norm(up)), 1e-12)
    out = np.zeros(len(cand_pos), bool)
    if len(core_pos) < 3 or len(cand_pos) == 0:
        return out
    # an orthonormal basis (a, b) of the plane normal to up
    a = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    basis = np.stack([a, np.cross(up, a)])
    fc, fx = core_pos @ basis.T, cand_pos @ basis.T
    hc, hx = core_pos @ up, cand_pos @ up
    lo, hi = col_bounds(fc)
    cell = max(float((hi - lo).max()) / cells, 1e-9)
    shape = np.floor((hi - lo) / cell).astype(np.int64) + 1
    kc = np.minimum(np.floor((fc - lo) / cell).astype(np.int64), shape - 1)
    lowest = np.full(int(shape[0] * shape[1]), np.inf)
    np.minimum.at(lowest, kc[:, 0] * shape[1] + kc[:, 1], hc)
    lowest[np.isinf(lowest)] = -np.inf  # a square the core does not occupy: nothing is under it
    kx = np.floor((fx - lo) / cell).astype(np.int64)
    inside = rows_all((kx >= 0) & (kx < shape))
    out[inside] = hx[inside] < lowest[kx[inside, 0] * shape[1] + kx[inside, 1]]
    return out & (hx > hc.min())


def contradicted(ids: np.ndarray, votes: Votes) -> np.ndarray:
    """bool [m]: Gaussians that won more pixels outside the masks than inside."""
    pos = np.searchsorted(votes.ids, ids)
    pos = np.minimum(pos, max(len(votes.ids) - 1, 0))
    found = (len(votes.ids) > 0) & (votes.ids[pos] == ids) if len(votes.ids) else np.zeros(len(ids), bool)
    out = np.zeros(len(ids), bool)
    out[found] = votes.outside[pos[found]] > votes.inside[pos[found]]
    return out


def complete_instance(positions, core_ids: np.ndarray, votes: Votes, *, resolution: int = 96,
                      dilate: int = 1, hull: str = "voxel", support_up: np.ndarray | None = None,
                      support: str = "column", ground_cut: bool = False, column_doublings: int = 0,
                      column_widen: float = 0.5) -> np.ndarray:
    """Sorted ids: core_ids plus the uncontradicted Gaussians inside their hull, and with ``support_up`` (a
    world up) those of the column under the core down to its ground (``support="column"``:
    ``deep_column``: searched to 3 times the core's extent below it, deeper at most ``column_doublings``
    times while it holds something all the way down; of a column searched deeper, what the views do not
    contradict and ``connected_to`` the core and what its hull keeps, its footprint widened by
    ``column_widen``) or those no view
    showed under the core's own surface (``support="under"``: ``under_members``, within the core's box).
    ``ground_cut`` (with the column): nor what of the hull or the column lies under the ground the column
    ends on plus the hull's margin (the ground layer's own thickness at the object's scale: a box around a
    facade seen down to its foot takes in the street and the ground inside the walls, and a column ending
    one bin above the densest keeps the layer's upper half).
    positions: the scene's [N, 3] array or a positions source (a store reads only the tiles whose bounds
    meet the box)."""
    if support not in ("column", "under"):
        raise ValueError(f"unknown support {support!r} (column, under)")
    positions = as_positions(positions)
    core_ids = sorted_unique(core_ids)
    if len(core_ids) == 0:
        return core_ids
    core_pos = positions.take(core_ids).astype(np.float64)
    lo, hi = col_bounds(core_pos)
    margin = (dilate + 1) * max(float((hi - lo).max()) / resolution, 1e-6)
    reach = margin if hull != "box" else margin + 0.5 * float(np.linalg.norm(hi - lo))  # the oriented box's corners
    cand, cand_pos = positions.in_box_positions(lo - reach, hi + reach)
    cand_pos = cand_pos.astype(np.float64)
    if hull == "box":
        inside = box_members(core_pos, cand_pos, margin=margin)
    elif hull == "convex":
        inside = convex_members(core_pos, cand_pos, margin=margin)
    elif hull == "voxel":
        inside = hull_members(core_pos, cand_pos, resolution=resolution, dilate=dilate)
    else:
        raise ValueError(f"unknown hull {hull!r} (voxel, convex, box)")
    add = cand[inside]
    if support_up is not None and support == "under":  # within the core's box: the candidates read above
        below = under_members(core_pos, cand_pos, support_up) & ~in_sorted(cand, votes.ids)
        add = union_sorted([add, cand[below]])
    elif support_up is not None:
        up = np.asarray(support_up, np.float64) / max(float(np.linalg.norm(support_up)), 1e-12)
        col, col_pos, under, top, deeper = deep_column(positions, core_pos, up, margin=margin,
                                                       doublings=column_doublings, widen=column_widen)
        if ground_cut and top is not None:  # the ground layer, to the hull's own margin above its densest bin
            inside &= cand_pos @ up > top + margin
            under &= col_pos @ up > top + margin
        add = cand[inside]
        if deeper and under.any():  # what the views show as something else bridges nothing
            under[under] = ~contradicted(col[under], votes)
            held = inside.copy()  # the core and what its hull keeps: the pole hangs from the head's underside
            held[inside] = ~contradicted(add, votes)
            under[under] = connected_to(np.concatenate([core_pos, cand_pos[held]]), col_pos[under])
        add = union_sorted([add, col[under]])
    add = add[~contradicted(add, votes)]
    return union_sorted([core_ids, add])
