"""3D binary morphology on voxel grids (numpy + numba): what recall completion needs, without scipy.ndimage.

    dilate(grid, iterations)   # scipy.ndimage.binary_dilation(grid, iterations=...) with its default
                               # 6-neighbour cross and False outside the grid
    fill_holes(grid)           # scipy.ndimage.binary_fill_holes(grid): False voxels not 6-connected to
                               # the grid's border become True

Both are tested against scipy.ndimage (tests/test_query_units.py). scipy.ndimage's import (~0.4 s) was paid
by every query for these two calls.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def dilate(grid: np.ndarray, iterations: int = 1) -> np.ndarray:
    g = np.asarray(grid, bool)
    for _ in range(max(0, int(iterations))):
        out = g.copy()
        out[1:] |= g[:-1]
        out[:-1] |= g[1:]
        out[:, 1:] |= g[:, :-1]
        out[:, :-1] |= g[:, 1:]
        out[:, :, 1:] |= g[:, :, :-1]
        out[:, :, :-1] |= g[:, :, 1:]
        g = out
    return g


def fill_holes(grid: np.ndarray) -> np.ndarray:
    g = np.ascontiguousarray(grid, bool)
    if g.ndim != 3:
        raise ValueError(f"fill_holes takes a 3D grid, got {g.ndim}D")
    if g.size == 0:
        return g.copy()
    return ~_outside(g)


@njit(cache=True, nogil=True)
def _outside(g):
    """bool grid: the False voxels reachable from the border through False voxels (6-connected)."""
    nx, ny, nz = g.shape
    seen = np.zeros(g.shape, np.bool_)
    stack = np.empty((g.size, 3), np.int64)
    top = 0
    for x in range(nx):
        for y in range(ny):
            for z in range(nz):
                if (x == 0 or y == 0 or z == 0 or x == nx - 1 or y == ny - 1 or z == nz - 1) and not g[x, y, z]:
                    seen[x, y, z] = True
                    stack[top, 0], stack[top, 1], stack[top, 2] = x, y, z
                    top += 1
    while top > 0:
        top -= 1
        x, y, z = stack[top, 0], stack[top, 1], stack[top, 2]
        for d in range(6):
            a, b, c = x, y, z
            if d == 0:
                a -= 1
            elif d == 1:
                a += 1
            elif d == 2:
                b -= 1
            elif d == 3:
                b += 1
            elif d == 4:
                c -= 1
            else:
                c += 1
            if 0 <= a < nx and 0 <= b < ny and 0 <= c < nz and not g[a, b, c] and not seen[a, b, c]:
                seen[a, b, c] = True
                stack[top, 0], stack[top, 1], stack[top, 2] = a, b, c
                top += 1
    return seen
