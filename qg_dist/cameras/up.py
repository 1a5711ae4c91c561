"""Which way is up: from the cameras when a scene has them, else from the scene's own shape.

    up = up_from_cameras(cams)                  # [3] unit vector, world frame
    up = up_from_points(source.positions.sample(200_000))
    up, how = world_up(config_up, cams=None, points=sample)   # an explicit config vector wins

Cameras. Whoever holds a camera keeps it level: its image x axis (``R[0]``, the right axis in world
coordinates) is horizontal even when it pitches down at the subject. So the world up is the direction most
orthogonal to all the right axes (the eigenvector of ``sum_i r_i r_i^T`` with the smallest eigenvalue,
nerfstudio's "vertical" orientation), signed to agree with the mean of the cameras' up vectors
(``-R[1]``). When the right axes do not span a plane (every camera faces the same way) that direction is not
defined, and the mean up vector, made orthogonal to the right axis, is the answer.

Scene. 3DGS scenes are trained in the frame of the tool that made them, and those frames have a coordinate
axis up: y down for COLMAP / OpenCV / Inria captures and the PlayCanvas / SuperSplat files, z up for Blender
and CAD exports. The candidate directions are therefore the six axis directions d = +-x, +-y, +-z, and the
scene says which one it rests on. A thing that stands rests on a base as wide as itself — feet, a stand's
legs, wheels, a flat bottom, a ground plane — while its top narrows (a head, a headstock, roofs). For each d
we take the lowest slab of the scene along d (heights h = p . d within ``slab`` of the robust extent above
the ``q`` quantile) and its *footprint*: the geometric mean, over the two other axes, of the slab's
5-95 % spread divided by the whole scene's. The up is the d of the widest footprint (ties broken in the
order -y, +z, +y, -z, +x, -x: the conventions above). Measured on the real scenes of ``../shared/data/real``
(guitar and biker: -y, footprint 1.09 and 1.07 against 0.77 for the runner-up; donut: +z, 0.78 against
0.73) and on the synthetic city and street (+z, 1.09 and 1.30 against 0.27). An enclosed room is the case
it cannot tell: its walls are as wide as its floor (the synthetic indoor room scores -y 1.27 against
+z 1.03), so give its cameras.json or ``--set views.up=[...]``; a capture tilted away from every axis also
needs one of those.

Cost: cameras O(n); points O(6 n log n) for the quantiles of an n-point sample (0.2 s at 200k points).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from qg_dist.cameras.model import Camera

# the candidate up directions, in the order that breaks ties (the tools' conventions: y down, then z up)
AXES = np.array([[0, -1, 0], [0, 0, 1], [0, 1, 0], [0, 0, -1], [1, 0, 0], [-1, 0, 0]], np.float64)


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not n > 0:
        raise ValueError("cannot normalise a zero vector")
    return v / n


def up_from_cameras(cams: Sequence[Camera]) -> np.ndarray:
    """[3] unit world up of a set of (roughly level) cameras; ValueError for no cameras."""
    if not len(cams):
        raise ValueError("no cameras to estimate the up direction from")
    R = np.stack([np.asarray(c.R, np.float64) for c in cams])  # [n, 3, 3] rows: right, down, forward
    rights, mean_up = R[:, 0], -R[:, 1].mean(axis=0)
    w, V = np.linalg.eigh(rights.T @ rights)  # ascending eigenvalues
    if w[1] > 1e-3 * w[2]:  # the right axes span a plane: its normal is the up
        up = V[:, 0]
        if float(up @ mean_up) < 0:
            up = -up
        if float(_unit(up) @ _unit(mean_up)) > 0.5:  # far from every camera's up: cameras not level
            return _unit(up)
    r = V[:, 2]  # the one right axis every camera shares
    return _unit(mean_up - (mean_up @ r) * r)


def footprints(points: np.ndarray, *, q: float = 0.002, slab: float = 0.05) -> np.ndarray:
    """[6] the footprint of the lowest slab along each of ``AXES`` (see the module docstring)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < 16:
        raise ValueError(f"{len(p)} finite points are too few to estimate the up direction")
    spread_all = np.maximum(np.ptp(np.quantile(p, [0.05, 0.95], axis=0), axis=0), 1e-12)
    out = np.zeros(len(AXES))
    for k, d in enumerate(AXES):
        ax = int(np.flatnonzero(d)[0])
        others = [a for a in range(3) if a != ax]
        h = p @ d
        lo, hi = np.quantile(h, [q, 1.0 - q])
        low = p[(h >= lo) & (h <= lo + slab * max(hi - lo, 1e-12))]
        if len(low) < 4:
            continue
        spread = np.ptp(np.quantile(low[:, others], [0.05, 0.95], axis=0), axis=0) / spread_all[others]
        out[k] = float(np.sqrt(np.prod(spread)))
    return out


def up_from_points(points: np.ndarray, **kw) -> np.ndarray:
    """[3] the axis direction the scene's points rest on (see the module docstring)."""
    return AXES[int(np.argmax(footprints(points, **kw)))].copy()


def world_up(configured: Sequence[float], *, cams: Sequence[Camera] | None = None,
             points: np.ndarray | None = None) -> tuple[np.ndarray, str]:
    """(unit up, where it came from): ``configured`` when it is not the zero vector ("config"), else the
    cameras' estimate ("cameras"), else the points' ("scene")."""
    c = np.asarray(configured, np.float64)
    if np.any(c != 0):
        return _unit(c), "config"
    if cams:
        return up_from_cameras(cams), "cameras"
    if points is None:
        raise ValueError("no cameras and no points to estimate the up direction from")
    return up_from_points(points), "scene"
