"""Which connected part of a view's mask each lifted candidate falls in: 2D evidence that two 3D clusters
are one object.

A thin part that wins no pixel (a lamp's pole, a floor lamp's stem) leaves a gap in 3D between the parts
it joins (the head and the base), wider than any density scale, so DBSCAN gives two clusters. The masks
still join them: in a view showing both, the mask is one region from the head down to the base. So per view
with a mask, the mask grown by its boundary band is cut into 8-connected components, and each candidate the
view lifts is given the component its centre projects into (-1: none, or behind the camera).
``cluster._join_touching`` joins a supported cluster to the chosen one when the views that lift both put
them in one component, in at least two views and in (1 + quorum) / 2 of the views that lift both. A blob
of a wrong mask is its own component; another object is another component unless the masks merge them,
in which case the views' own evidence is that the two are one region.

Cost: per view, a union-find over the pixels of the mask's box, and one projection per lifted candidate.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from qg_dist.query.consistency import ViewMask, project_pixels
from qg_dist.query.dbscan import _find  # union-find with path halving


@nb.njit(cache=True, nogil=True)
def _components(g):
    """int64 [H, W]: the 8-connected components of g (0, 1, ... in raster order of their first pixel),
    -1 outside g."""
    h, w = g.shape
    parent = np.arange(h * w)
    for r in range(h):
        for c in range(w):
            if not g[r, c]:
                continue
            i = r * w + c
            for dr, dc in ((0, -1), (-1, -1), (-1, 0), (-1, 1)):  # the neighbours already visited
                rr, cc = r + dr, c + dc
                if 0 <= rr and 0 <= cc < w and g[rr, cc]:
                    a, b = _find(parent, i), _find(parent, rr * w + cc)
                    if a != b:
                        parent[max(a, b)] = min(a, b)
    out = np.full((h, w), -1, np.int64)
    label = np.full(h * w, -1, np.int64)
    k = 0
    for r in range(h):
        for c in range(w):
            if g[r, c]:
                root = _find(parent, r * w + c)
                if label[root] < 0:
                    label[root] = k
                    k += 1
                out[r, c] = label[root]
    return out


def components_reference(g: np.ndarray) -> np.ndarray:
    """``_components`` by flood fill in plain Python (the reference it is tested against)."""
    g = np.asarray(g, bool)
    h, w = g.shape
    out = np.full((h, w), -1, np.int64)
    k = 0
    for r0 in range(h):
        for c0 in range(w):
            if not g[r0, c0] or out[r0, c0] >= 0:
                continue
            out[r0, c0] = k
            stack = [(r0, c0)]
            while stack:
                r, c = stack.pop()
                for dr in (-1, 0, 1):
                    for dc in (-1, 0, 1):
                        rr, cc = r + dr, c + dc
                        if 0 <= rr < h and 0 <= cc < w and g[rr, cc] and out[rr, cc] < 0:
                            out[rr, cc] = k
                            stack.append((rr, cc))
            k += 1
    return out


def components(g: np.ndarray) -> np.ndarray:
    """The components of ``g`` (``_components``), computed on the box of its True pixels."""
    g = np.asarray(g, bool)
    out = np.full(g.shape, -1, np.int64)
    if not g.any():
        return out
    rows, cols = np.flatnonzero(g.any(axis=1)), np.flatnonzero(g.any(axis=0))
    r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    out[r0:r1, c0:c1] = _components(np.ascontiguousarray(g[r0:r1, c0:c1]))
    return out


def lifted_parts(masks: list[ViewMask], points: np.ndarray, hits: list[np.ndarray]) -> list[np.ndarray]:
    """Per view: [len(hits[v])] int64, the component of that view's grown mask that each lifted point
    (``points[hits[v]]``, centres) projects into; -1 when it projects into none."""
    out = []
    for vm, h in zip(masks, hits):
        h = np.asarray(h, np.int64)
        if len(h) == 0 or vm.camera is None:
            out.append(np.full(len(h), -1, np.int64))
            continue
        lab = components(vm.grown)
        u, v, ok = project_pixels(points[h], vm.camera)
        out.append(np.where(ok, lab[v, u], -1))
    return out
