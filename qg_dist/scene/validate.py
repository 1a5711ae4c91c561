"""Checks that a loaded scene can be rendered: float32 columns, finite values, non-zero quaternions.

Notes: the checks walk each column in row chunks (``chunk`` rows, default 2^18), so the only temporaries
are one boolean chunk at a time: O(N) time, O(chunk) extra memory, fine at 10^8 Gaussians. Normals and
``extra`` columns are not checked for finiteness (the renderer never reads them).
"""

from __future__ import annotations

import os

import numpy as np

from qg_dist.errors import QGInputError
from qg_dist.scene.model import GaussianScene

CHUNK_ROWS = 1 << 18


def _column_names(scene: GaussianScene) -> dict[str, list[str]]:
    """PLY property name of every column of each array (flattened in C order past the row axis)."""
    k = scene.sh.shape[1] - 1
    sh = [f"f_dc_{c}" for c in range(3)]
    # sh[:, 1 + j, c] = f_rest[c * K + j]; flattened sh[:, 1:, :] is (j, c) row-major
    sh += [f"f_rest_{c * k + j}" for j in range(k) for c in range(3)]
    return {
        "positions": ["x", "y", "z"],
        "scales": ["scale_0", "scale_1", "scale_2"],
        "quats": ["rot_0", "rot_1", "rot_2", "rot_3"],
        "opacity": ["opacity"],
        "sh": sh,
    }


def _order_key(name: str) -> int:
    order = ["x", "y", "z", "f_dc", "f_rest", "opacity", "scale", "rot"]
    base = name.rsplit("_", 1)[0] if name[-1].isdigit() else name
    idx = int(name.rsplit("_", 1)[1]) if name[-1].isdigit() else 0
    return order.index(base) * 1000 + idx if base in order else 99_000


def validate_scene(scene: GaussianScene, path: str | os.PathLike | None = None, *, first_index: int = 0,
                   chunk: int = CHUNK_ROWS) -> None:
    """Raise QGInputError(path, ...) naming every problem found.

    - any column not float32 (wrong dtype),
    - NaN or +-inf in positions, scales, rotations, opacity or SH (per PLY property, with counts),
    - quaternions with all four components zero (count and the first vertex; ``first_index`` offsets the
      reported index when ``scene`` is a block of a larger file).
    """
    arrays = {"positions": scene.positions, "scales": scene.scales, "quats": scene.quats,
              "opacity": scene.opacity, "sh": scene.sh}
    if scene.normals is not None:
        arrays["normals"] = scene.normals
    bad_types = [f"{name} is {arr.dtype}" for name, arr in arrays.items() if arr.dtype != np.float32]
    bad_types += [f"extra {name!r} is {arr.dtype}" for name, arr in scene.extra.items() if arr.dtype != np.float32]
    if bad_types:
        raise QGInputError(path, f"wrong dtypes (expected float32): {', '.join(bad_types)}")

    n = len(scene)
    names = _column_names(scene)
    nan_counts: dict[str, int] = {}
    inf_counts: dict[str, int] = {}
    for key, cols in names.items():
        arr = arrays[key]
        nan = np.zeros(len(cols), np.int64)
        inf = np.zeros(len(cols), np.int64)
        for lo in range(0, n, chunk):
            part = arr[lo:lo + chunk].reshape(-1, len(cols))  # a view for contiguous columns
            fin = np.isfinite(part)
            if fin.all():
                continue
            notfin = ~fin
            nans = np.isnan(part)
            nan += nans.sum(axis=0)
            inf += (notfin & ~nans).sum(axis=0)
        for name, a, b in zip(cols, nan, inf):
            if a:
                nan_counts[name] = int(a)
            if b:
                inf_counts[name] = int(b)
    if nan_counts or inf_counts:
        parts = []
        for name in sorted(set(nan_counts) | set(inf_counts), key=_order_key):
            what = []
            if name in nan_counts:
                what.append(f"{nan_counts[name]} NaN")
            if name in inf_counts:
                what.append(f"{inf_counts[name]} inf")
            parts.append(f"{name} has {' and '.join(what)}")
        raise QGInputError(path, f"non-finite values in {n} Gaussians: {'; '.join(parts)}")

    zero = 0
    first = -1
    q = scene.quats
    for lo in range(0, n, chunk):
        nz = (q[lo:lo + chunk] != 0).any(axis=1)
        if nz.all():
            continue
        z = np.flatnonzero(~nz)
        if first < 0:
            first = lo + int(z[0])
        zero += len(z)
    if zero:
        raise QGInputError(path, f"{zero} of {n} Gaussians have a zero quaternion (rot_0..rot_3 all 0), "
                                 f"first at vertex {first_index + first}")
