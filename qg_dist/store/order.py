"""Front-to-back order of the kd cells for a camera position.

At every split, the child on the camera's side of the plane goes first (camera exactly on the plane:
left first; index splits, whose children share one cell: left, the lower source ids, first). This is a
visibility order for the cells: a ray from the camera crosses each split plane at most once, from the
camera's side to the other, so it never enters a cell listed earlier after one listed later (tested by
walking rays through the cells in ``tests/test_tiles_order.py``).
"""

from __future__ import annotations

import numpy as np

from qg_dist.store.kdtree import AXIS_INDEX, AXIS_LEAF, KdTree


def front_to_back(tree: KdTree, eye: np.ndarray) -> np.ndarray:
    """Tile ids [T] int32, nearest cells first, for a camera centred at ``eye`` [3] (world space)."""
    eye = np.asarray(eye, np.float64).reshape(3)
    out = np.empty(tree.n_tiles, np.int32)
    k = 0
    stack = [0]
    while stack:
        node = stack.pop()
        a = int(tree.axis[node])
        if a == AXIS_LEAF:
            out[k] = tree.tile[node]
            k += 1
            continue
        near, far = int(tree.left[node]), int(tree.right[node])
        if a != AXIS_INDEX and eye[a] > tree.value[node]:
            near, far = far, near
        stack.append(far)
        stack.append(near)
    return out


def camera_order(tree: KdTree, cam) -> np.ndarray:
    """``front_to_back`` for a :class:`~qg_dist.cameras.model.Camera`."""
    return front_to_back(tree, cam.center)
